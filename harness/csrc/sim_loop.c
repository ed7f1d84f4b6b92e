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

enum {
    C_X, C_Y, C_THETA, C_DISTANCE, C_X_MEAS, C_Y_MEAS, C_OMEGA_GYRO, C_A_L, C_A_R,
    C_OMEGA_L, C_OMEGA_R, C_V_CMD, C_OMEGA_CMD, C_E1, C_E2, C_SIN_E3, C_COS_E3,
    C_COS_THETA_HAT, C_SIN_THETA_HAT, C_A_HAT_L, C_A_HAT_R, C_PRED_ERR,
    C_V_TRUE, C_OMEGA_TRUE, C_STATUS, N_COLUMNS
};

/* Reference columns, row-major (n, 6): x_ref y_ref cos_theta_ref
 * sin_theta_ref v_ref omega_ref. Noise columns (n, 3): X Y gyro. */
enum { R_X, R_Y, R_COS, R_SIN, R_V, R_OMEGA, N_REF };
enum { N_X, N_Y, N_GYRO, N_NOISE };

typedef struct {
    double X0, Y0, theta0;          /* initial pose */
    double a_hat_L0, a_hat_R0;      /* initial estimates */
    double alpha0, beta0;           /* observer state from the heading guess */
    double divergence_bound;        /* m from the reference: stop beyond it */
    int32_t slip_by_position;       /* 0: slip_L/slip_R arrays; 1: sand patches */
    double sand_spacing, sand_length, sand_offset, sand_a_L, sand_a_R;
} wmr_sim_setup;

int32_t wmr_sim_columns(void) { return N_COLUMNS; }
int32_t wmr_sim_real_size(void) { return (int32_t)sizeof(wmr_real); }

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
int32_t wmr_sim_run(const wmr_params *p, const wmr_sim_setup *c, int64_t n,
                    const double *ref, const double *slip_L, const double *slip_R,
                    const double *noise, double *trace, int64_t *stop, int32_t *last_status)
{
    wmr_plant_params pp;
    wmr_plant_state x;
    wmr_state s;
    double omega_true_prev = 0.0; /* the robot is at rest before t = 0 */
    int64_t k;
    int32_t status = 0, reason = 0;

    pp.b = (double)p->b;
    pp.r = (double)p->r;
    pp.h = (double)p->Ts;
    x.X = c->X0; x.Y = c->Y0; x.theta = c->theta0; x.distance = 0.0;
    s.a_hat_L = (wmr_real)c->a_hat_L0; s.a_hat_R = (wmr_real)c->a_hat_R0;
    s.alpha = (wmr_real)c->alpha0; s.beta = (wmr_real)c->beta0;
    s.v_prev = 0; s.omega_prev = 0;

    for (k = 0; k < n; ++k) {
        const double *rk = ref + k * N_REF, *nk = noise + k * N_NOISE;
        double *row = trace + k * N_COLUMNS;
        double aL, aR, gyro = omega_true_prev + nk[N_GYRO];
        wmr_inputs in;
        wmr_outputs out;
        wmr_plant_inputs pin;
        wmr_plant_outputs pout;
        double dist = hypot(x.X - rk[R_X], x.Y - rk[R_Y]);

        if (!(dist <= c->divergence_bound)) { reason = 2; break; }
        if (c->slip_by_position) sand(c, x.distance, &aL, &aR);
        else { aL = slip_L[k]; aR = slip_R[k]; }

        in.X = (wmr_real)(x.X + nk[N_X]);
        in.Y = (wmr_real)(x.Y + nk[N_Y]);
        in.x_ref = (wmr_real)rk[R_X];
        in.y_ref = (wmr_real)rk[R_Y];
        in.cos_theta_ref = (wmr_real)rk[R_COS];
        in.sin_theta_ref = (wmr_real)rk[R_SIN];
        in.v_ref = (wmr_real)rk[R_V];
        in.omega_ref = (wmr_real)rk[R_OMEGA];
        in.omega_gyro = (wmr_real)gyro;
        status = wmr_step(p, &in, &s, &out);

        row[C_X] = x.X; row[C_Y] = x.Y; row[C_THETA] = x.theta; row[C_DISTANCE] = x.distance;
        row[C_X_MEAS] = (double)in.X; row[C_Y_MEAS] = (double)in.Y;
        row[C_OMEGA_GYRO] = (double)in.omega_gyro; row[C_A_L] = aL; row[C_A_R] = aR;
        row[C_OMEGA_L] = (double)out.omega_L; row[C_OMEGA_R] = (double)out.omega_R;
        row[C_V_CMD] = (double)out.v; row[C_OMEGA_CMD] = (double)out.omega;
        row[C_E1] = (double)out.e1; row[C_E2] = (double)out.e2;
        row[C_SIN_E3] = (double)out.sin_e3; row[C_COS_E3] = (double)out.cos_e3;
        row[C_COS_THETA_HAT] = (double)out.cos_theta_hat;
        row[C_SIN_THETA_HAT] = (double)out.sin_theta_hat;
        row[C_A_HAT_L] = (double)out.a_hat_L; row[C_A_HAT_R] = (double)out.a_hat_R;
        row[C_PRED_ERR] = (double)out.prediction_error;
        row[C_STATUS] = (double)status;
        row[C_V_TRUE] = 0.0; row[C_OMEGA_TRUE] = 0.0;
        if (status < 0) { reason = 1; break; }

        /* Zero-order hold: the wheel speeds act over [t_k, t_k + Ts). */
        pin.omega_L = (double)out.omega_L; pin.omega_R = (double)out.omega_R;
        pin.a_L = aL; pin.a_R = aR;
        wmr_plant_step(&pp, &pin, &x, &pout);
        row[C_V_TRUE] = pout.v; row[C_OMEGA_TRUE] = pout.omega;
        omega_true_prev = pout.omega;
    }
    *stop = k;
    *last_status = status;
    return reason;
}
