/*
 * libFuzzer target for one build of the generated EKF peer (double or
 * float, chosen by the include path): wmr_ekf_configure on fuzzed
 * parameters, then wmr_ekf_step on fuzzed inputs and state. The first byte
 * picks how the rest becomes structs:
 *   bit 0: parameters folded into the envelope of robots and sensors the
 *          filter is for (fold_params);
 *   bit 1: inputs and state folded into finite values, h in [0, 0.1) s, and
 *          the covariance made positive definite (variances in [1e-4, 1),
 *          correlations below 1/6: diagonally dominant);
 *   otherwise raw bytes (any bit pattern: NaN, inf, denormals).
 * Aborts when the contract of wmr_ekf.h breaks: a rejected configuration
 * leaves *c bit-identical; the status is out->status; on an error the state
 * is bit-identical and every output zero; on success the inputs it read
 * and the state were finite, the new state and outputs are finite, the
 * variances positive, at most one of FIX_USED and FIX_GATED set, and, with
 * both folds (in that envelope: at absurd scales, b = 1 mm with r = 40 m or
 * b = r = 1e50, the covariance spans 1e-5 to 1e95 and no real type holds
 * its definiteness), in double the new covariance is positive definite
 * (Cholesky).
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "wmr_ekf.h"

/* A finite value in [lo, lo + span): finite x folded, anything else lo. */
static wmr_ekf_real into(wmr_ekf_real x, double lo, double span)
{
    const double a = fabs((double)x);
    return (wmr_ekf_real)(isfinite(a) ? lo + fmod(a, span) : lo);
}

/* The envelope of robots and sensors the filter is for: b in [0.1, 2) m,
 * r in [0.02, 0.5) m, fixes of 1 cm to 3 m, gyros of 1e-3 to 0.1 rad/s. */
static void fold_params(wmr_ekf_params *p)
{
    p->b = into(p->b, 0.1, 1.9);
    p->r = into(p->r, 0.02, 0.48);
    p->q_pose = into(p->q_pose, 1e-6, 1.0);
    p->q_u = into(p->q_u, 1e-8, 1e-2);
    p->q_b = into(p->q_b, 1e-10, 1e-4);
    p->r_fix = into(p->r_fix, 1e-4, 10.0);
    p->r_gyro = into(p->r_gyro, 1e-6, 1e-2);
    p->gate_fix = into(p->gate_fix, 1.0, 100.0);
    p->switch_variance = into(p->switch_variance, 0.0, 0.1);
    p->switch_refractory = into(p->switch_refractory, 0.0, 5.0);
    p->switch_gate_gyro = into(p->switch_gate_gyro, 1.0, 100.0);
    p->switch_gate_fix = into(p->switch_gate_fix, 1.0, 100.0);
    p->switch_bias_fix_window = into(p->switch_bias_fix_window, 0.0, 5.0);
}

/* The covariance's upper triangle, row by row, as the state stores it. */
static wmr_ekf_real *cov(wmr_ekf_state *s, int i, int j)
{
    static const int row_start[6] = {0, 6, 11, 15, 18, 20};
    if (i > j) {
        const int t = i;
        i = j;
        j = t;
    }
    return &s->P00 + row_start[i] + (j - i);
}

static void fold_signals(wmr_ekf_inputs *in, wmr_ekf_state *s)
{
    wmr_ekf_real *a = (wmr_ekf_real *)in, *x = &s->X;
    size_t k;
    int i, j;
    for (k = 0; k < (size_t)WMR_EKF_N_INPUTS; ++k) {
        a[k] = into(a[k], -10.0, 20.0);
    }
    in->h = into(in->h, 0.0, 0.1);
    in->fix_age = into(in->fix_age, 0.0, 0.5);
    for (k = 0; k < 6; ++k) {
        x[k] = into(x[k], -10.0, 20.0);
    }
    s->u_L = into(s->u_L, 0.2, 1.0);
    s->u_R = into(s->u_R, 0.2, 1.0);
    for (i = 0; i < 6; ++i) {
        *cov(s, i, i) = into(*cov(s, i, i), 1e-4, 1.0);
    }
    for (i = 0; i < 6; ++i) {
        for (j = i + 1; j < 6; ++j) {
            const double c = (double)into(*cov(s, i, j), -1.0, 2.0) / 6.0;
            *cov(s, i, j) = (wmr_ekf_real)(c * sqrt((double)*cov(s, i, i) *
                                                    (double)*cov(s, j, j)));
        }
    }
    s->switch_timer = into(s->switch_timer, 0.0, 2.0);
    s->switch_fix_count = (wmr_ekf_real)floor((double)into(s->switch_fix_count, 0.0, 3.0));
    s->fix_timer = into(s->fix_timer, 0.0, 5.0);
}

static int all_finite(const wmr_ekf_real *x, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(x[i])) {
            return 0;
        }
    }
    return 1;
}

/* Cholesky in double: 1 if the covariance of *s is positive definite. */
static int positive_definite(wmr_ekf_state *s)
{
    double L[6][6];
    int i, j, k;
    memset(L, 0, sizeof L);
    for (j = 0; j < 6; ++j) {
        double d = (double)*cov(s, j, j);
        for (k = 0; k < j; ++k) {
            d -= L[j][k] * L[j][k];
        }
        if (!(d > 0.0)) {
            return 0;
        }
        L[j][j] = sqrt(d);
        for (i = j + 1; i < 6; ++i) {
            double e = (double)*cov(s, i, j);
            for (k = 0; k < j; ++k) {
                e -= L[i][k] * L[j][k];
            }
            L[i][j] = e / L[j][j];
        }
    }
    return 1;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    wmr_ekf_params p;
    wmr_ekf_config c, c_before;
    wmr_ekf_inputs in;
    wmr_ekf_state s, before;
    wmr_ekf_outputs out;
    int32_t status;
    int folded;
    if (size < 1 + sizeof p + sizeof in + sizeof s) {
        return 0;
    }
    memcpy(&p, data + 1, sizeof p);
    memcpy(&in, data + 1 + sizeof p, sizeof in);
    memcpy(&s, data + 1 + sizeof p + sizeof in, sizeof s);
    folded = (data[0] & 3u) == 3u;
    if ((data[0] & 1u) != 0u) {
        fold_params(&p);
    }
    if ((data[0] & 2u) != 0u) {
        fold_signals(&in, &s);
    }
    before = s;
    memset(&c, 0xA5, sizeof c);
    c_before = c;
    if (wmr_ekf_configure(&p, &c) != WMR_EKF_OK) {
        if (memcmp(&c, &c_before, sizeof c) != 0) {
            abort(); /* config changed on a rejected configuration */
        }
        return 0;
    }
    memset(&out, 0x5A, sizeof out);
    status = wmr_ekf_step(&c, &in, &s, &out);
    if (status != out.status) {
        abort();
    }
    if (status < 0) {
        if (memcmp(&before, &s, sizeof s) != 0) {
            abort(); /* state changed on error */
        }
        if (!(out.nis_gyro == 0 && out.innovation_gyro == 0 && out.nis_fix == 0 &&
              out.innovation_fix_X == 0 && out.innovation_fix_Y == 0)) {
            abort(); /* outputs not zeroed on error */
        }
        if (status != WMR_EKF_ERR_INPUT && status != WMR_EKF_ERR_STATE &&
            status != WMR_EKF_ERR_INNOVATION && status != WMR_EKF_ERR_COVARIANCE &&
            status != WMR_EKF_ERR_OUTPUT) {
            abort(); /* not a status the header lists */
        }
        return 0;
    }
    if (status > (WMR_EKF_FLAG_FIX_USED | WMR_EKF_FLAG_FIX_GATED | WMR_EKF_FLAG_SWITCH) ||
        ((status & WMR_EKF_FLAG_FIX_USED) && (status & WMR_EKF_FLAG_FIX_GATED))) {
        abort();
    }
    if (!isfinite(in.omega_L) || !isfinite(in.omega_R) || !isfinite(in.h) ||
        !isfinite(in.omega_gyro) || !(in.h >= 0) ||
        !all_finite(&before.X, (size_t)WMR_EKF_N_STATE)) {
        abort(); /* a non-finite input or state was not reported */
    }
    if (in.fix_valid != 0 &&
        !(isfinite(in.X_fix) && isfinite(in.Y_fix) && isfinite(in.fix_age))) {
        abort();
    }
    if (!all_finite(&s.X, (size_t)WMR_EKF_N_STATE) ||
        !all_finite(&out.nis_gyro, (size_t)WMR_EKF_N_OUTPUTS)) {
        abort();
    }
    if (!(s.P00 > 0 && s.P11 > 0 && s.P22 > 0 && s.P33 > 0 && s.P44 > 0 && s.P55 > 0)) {
        abort();
    }
    /* In float the Joseph form can lose definiteness in that envelope too
     * (a vague slip prior met by a 1e-3 rad/s gyro and 1 cm fixes in one
     * step; the header promises positive variances only): checked in double. */
    if (folded && sizeof(wmr_ekf_real) == sizeof(double) && !positive_definite(&s)) {
        abort(); /* the Joseph form lost positive definiteness */
    }
    return 0;
}
