"""Every symbol of the design, with the assumptions the paper states.

Geometry and gains are positive (Section VI, (10), (17), (23)); slip
parameters a_k = 1/(1 - i_k) are positive because i_k lies in [0, 1)
(Assumption 1, (14)). Estimation errors, tracking errors and velocities are
merely real.
"""

import sympy as sp

t = sp.Symbol("t", real=True)

# Geometry (Section II): wheel separation b, wheel radius r.
b, r = sp.symbols("b r", positive=True)

# Gains: (10) k1..k3, (17) rho_1, rho_2, (23) L, composite law gamma (gyro
# prediction error) and gamma_v (speed prediction error).
k1, k2, k3 = sp.symbols("k1 k2 k3", positive=True)
rho_L, rho_R = sp.symbols("rho_L rho_R", positive=True)
L = sp.Symbol("L", positive=True)
gamma = sp.Symbol("gamma", positive=True)
gamma_v = sp.Symbol("gamma_v", positive=True)

# Slip: ratios (2), parameters (14), estimates, estimation errors.
i_L, i_R = sp.symbols("i_L i_R", nonnegative=True)
a_L, a_R = sp.symbols("a_L a_R", positive=True)
a_hat_L, a_hat_R = sp.symbols("ahat_L ahat_R", positive=True)
a_til_L, a_til_R = sp.symbols("atilde_L atilde_R", real=True)
# Unknown update rates d(ahat_k)/dt, solved for by the toolkit.
da_L, da_R = sp.symbols("dahat_L dahat_R", real=True)

# Wheel angular speeds and body velocities. (v, w) are the commanded
# auxiliary inputs of (10); the robot's true body velocities follow from (4).
omega_L, omega_R = sp.symbols("omega_L omega_R", real=True)
v, w = sp.symbols("v omega", real=True)

# Reference velocities (5) and tracking errors (8).
v_r, w_r = sp.symbols("v_r omega_r", real=True)
e1, e2, e3 = sp.symbols("e1 e2 e3", real=True)

# Measured yaw-rate prediction error of the composite law.
pred_err = sp.Symbol("epsilon_omega", real=True)
# Measured speed prediction error: odometric speed (position increments
# projected on the heading estimate) minus the commanded speed.
pred_err_v = sp.Symbol("epsilon_v", real=True)

# Observer (22)-(23): states, estimates, and estimation errors.
alpha, beta = sp.symbols("alpha beta", real=True)
z3_til, z4_til = sp.symbols("ztilde_3 ztilde_4", real=True)
# Velocities fed to the observer, when they differ from the true ones.
v_obs, w_obs = sp.symbols("v_o omega_o", real=True)

# Sample period of the discrete step.
Ts = sp.Symbol("T_s", positive=True)

# Gyro bias: the bias, its estimate's error btilde = beta_g -
# betahat_g, the bias update gain, and the time derivative of the true speed
# (the bias observer's Lyapunov weight is v(t)).
beta_g = sp.Symbol("beta_g", real=True)
b_til = sp.Symbol("btilde_g", real=True)
rho_b = sp.Symbol("rho_b", positive=True)
v_dot = sp.Symbol("vdot", real=True)

# Gains-file keys (design.config) of the geometry and gain symbols.
GAIN_SYMBOLS = {"b": b, "r": r, "k1": k1, "k2": k2, "k3": k3, "rho_L": rho_L, "rho_R": rho_R,
                "gamma": gamma, "gamma_v": gamma_v, "L": L, "rho_b": rho_b}

# Pose and reference as functions of time, for differentiating (8).
X, Y, theta = (sp.Function(n, real=True)(t) for n in ("X", "Y", "theta"))
X_r, Y_r, theta_r = (sp.Function(n, real=True)(t) for n in ("X_r", "Y_r", "theta_r"))
