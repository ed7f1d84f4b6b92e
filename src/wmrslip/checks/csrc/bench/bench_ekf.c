/* Tight loop over the generated wmr_ekf_step (the EKF peer); compiled once
 * per real type with -DBENCH_FN=bench_wmr_ekf_<real>, that build's include
 * path and its exported names renamed. Its samples are not the step's
 * table: ekf_table.h (written by bench_step.py) holds BENCH_TABLE rows of
 * a filter run, each the inputs (WMR_EKF_N_INPUTS reals, then fix_valid)
 * and the state before the step. */
#include <stdlib.h>

#include "timing.h"
#include "wmr_ekf.h"
#include "ekf_table.h"

static wmr_ekf_inputs ekf_ins[BENCH_TABLE];
static wmr_ekf_state ekf_sts[BENCH_TABLE];
static volatile double bench_sink_ekf;

double BENCH_FN(const double *tab, long n)
{
    wmr_ekf_params p;
    wmr_ekf_config c;
    wmr_ekf_outputs out;
    double acc = 0.0, t0, t1;
    long k;
    size_t i, j;
    (void)tab;
    wmr_ekf_params_default(&p);
    if (wmr_ekf_configure(&p, &c) != WMR_EKF_OK) {
        abort();
    }
    for (i = 0; i < BENCH_TABLE; ++i) {
        const double *row = EKF_TABLE[i];
        wmr_ekf_real *a = (wmr_ekf_real *)&ekf_ins[i], *b = (wmr_ekf_real *)&ekf_sts[i];
        for (j = 0; j < (size_t)WMR_EKF_N_INPUTS; ++j) {
            a[j] = (wmr_ekf_real)row[j];
        }
        ekf_ins[i].fix_valid = (int32_t)row[WMR_EKF_N_INPUTS];
        for (j = 0; j < (size_t)WMR_EKF_N_STATE; ++j) {
            b[j] = (wmr_ekf_real)row[WMR_EKF_N_INPUTS + 1 + j];
        }
    }
    t0 = bench_now_ns();
    for (k = 0; k < n; ++k) {
        wmr_ekf_state s;
        i = (size_t)k & (BENCH_TABLE - 1);
        s = ekf_sts[i];
        acc += (double)wmr_ekf_step(&c, &ekf_ins[i], &s, &out) + (double)s.X + (double)out.nis_gyro;
    }
    t1 = bench_now_ns();
    bench_sink_ekf = acc;
    return (t1 - t0) / (double)n;
}
