/* Closed-loop simulation in C: the generated controller step (wmr.h, double
 * or float) and the generated plant step (wmr_plant.h, double), driven over
 * precomputed reference, slip and noise arrays. The caller owns all memory.
 * Same sequence as harness/sim.py:run_python (see its docstring):
 *   gyro = true omega of the previous period + noise; slip from the time
 *   arrays or the sand patches at the travelled distance; wmr_step; wheel
 *   speeds held over the period; one RK4 plant step of (4).
 * The trace row layout is TRACE_COLUMNS in harness/sim.py. */
#include <math.h>
#include <stdint.h>

#include "wmr.h"
#include "wmr_plant.h"
#include "wmr_sim_types.h" /* wmr_sim_setup and the C_/R_/N_ column indices */

int32_t wmr_sim_real_size(void) { return (int32_t)sizeof(wmr_real); }
int32_t wmr_sim_setup_size(void) { return (int32_t)sizeof(wmr_sim_setup); }

static void sand(const wmr_sim_setup *c, double distance, double *aL, double *aR)
{
    double d = distance - c->sand_offset;
    int on = d >= 0.0 && fmod(d, c->sand_spacing) < c->sand_length;
    *aL = on ? c->sand_a_L : 1.0;
    *aR = on ? c->sand_a_R : 1.0;
}

/* Returns the stop reason (0 completed, 1 step error, 2 diverged); *stop is
 * the first sample not completed (n if completed), *last_status the step's
 * status there. */
int32_t wmr_sim_run(const wmr_config *cfg, const wmr_plant_params *pp,
                    const wmr_sim_setup *c, int64_t n,
                    const double *ref, const double *slip_L, const double *slip_R,
                    const double *noise, double *trace, int64_t *stop, int32_t *last_status)
{
    wmr_plant_state x;
    wmr_state s;
    double omega_true_prev = 0.0; /* the robot is at rest before t = 0 */
    int64_t k;
    int32_t status = 0, reason = 0;

    x.X = c->X0; x.Y = c->Y0; x.theta = c->theta0; x.distance = 0.0;
    status = wmr_init(cfg, (wmr_real)c->X0, (wmr_real)c->Y0, (wmr_real)c->heading_guess,
                      (wmr_real)c->a_hat_L0, (wmr_real)c->a_hat_R0, &s);
    if (status < 0) { *stop = 0; *last_status = status; return 1; }

    for (k = 0; k < n; ++k) {
        const double *rk = ref + k * N_REF, *nk = noise + k * N_NOISE;
        double *row = trace + k * N_COLUMNS;
        double aL, aR, gyro = omega_true_prev + nk[N_GYRO];
        wmr_inputs in;
        wmr_outputs out;
        wmr_plant_inputs pin;
        wmr_plant_outputs pout;
        double dist = hypot(x.X - rk[R_X_REF], x.Y - rk[R_Y_REF]);

        if (!(dist <= c->divergence_bound)) { reason = 2; break; }
        if (c->slip_by_position) sand(c, x.distance, &aL, &aR);
        else { aL = slip_L[k]; aR = slip_R[k]; }

        in.X = (wmr_real)(x.X + nk[N_X]);
        in.Y = (wmr_real)(x.Y + nk[N_Y]);
        in.x_ref = (wmr_real)rk[R_X_REF];
        in.y_ref = (wmr_real)rk[R_Y_REF];
        in.cos_theta_ref = (wmr_real)rk[R_COS_THETA_REF];
        in.sin_theta_ref = (wmr_real)rk[R_SIN_THETA_REF];
        in.v_ref = (wmr_real)rk[R_V_REF];
        in.omega_ref = (wmr_real)rk[R_OMEGA_REF];
        in.omega_gyro = (wmr_real)gyro;
        status = wmr_step(cfg, &in, &s, &out);

        row[C_X] = x.X; row[C_Y] = x.Y; row[C_THETA] = x.theta; row[C_DISTANCE] = x.distance;
        row[C_X_MEAS] = (double)in.X; row[C_Y_MEAS] = (double)in.Y;
        row[C_OMEGA_GYRO] = (double)in.omega_gyro; row[C_A_L] = aL; row[C_A_R] = aR;
        row[C_OMEGA_L] = (double)out.omega_L; row[C_OMEGA_R] = (double)out.omega_R;
        row[C_V_CMD] = (double)out.v; row[C_OMEGA_CMD] = (double)out.omega;
        row[C_E1_HAT] = (double)out.e1; row[C_E2_HAT] = (double)out.e2;
        row[C_SIN_E3_HAT] = (double)out.sin_e3; row[C_COS_E3_HAT] = (double)out.cos_e3;
        row[C_COS_THETA_HAT] = (double)out.cos_theta_hat;
        row[C_SIN_THETA_HAT] = (double)out.sin_theta_hat;
        row[C_A_HAT_L] = (double)out.a_hat_L; row[C_A_HAT_R] = (double)out.a_hat_R;
        row[C_PREDICTION_ERROR] = (double)out.prediction_error;
        row[C_STATUS] = (double)status;
        row[C_V_TRUE] = 0.0; row[C_OMEGA_TRUE] = 0.0;
        if (status < 0) { reason = 1; break; }

        /* Zero-order hold: the wheel speeds act over [t_k, t_k + Ts). */
        pin.omega_L = (double)out.omega_L; pin.omega_R = (double)out.omega_R;
        pin.a_L = aL; pin.a_R = aR;
        wmr_plant_step(pp, &pin, &x, &pout);
        row[C_V_TRUE] = pout.v; row[C_OMEGA_TRUE] = pout.omega;
        omega_true_prev = pout.omega;
    }
    *stop = k;
    *last_status = status;
    return reason;
}
