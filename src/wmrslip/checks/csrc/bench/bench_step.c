/* Tight loop over the generated wmr_step; compiled once per build with
 * -DBENCH_FN=bench_wmr_<law>_<real> and that build's include path. The
 * configuration is made once (wmr_configure), as firmware does. */
#include <stdlib.h>
#include <string.h>

#include "timing.h"
#include "wmr.h"

static wmr_inputs ins[BENCH_TABLE];
static wmr_state sts[BENCH_TABLE];
static volatile double bench_sink_step;

double BENCH_FN(const double *tab, long n)
{
    wmr_params p;
    wmr_config c;
    wmr_real *pr = (wmr_real *)&p;
    wmr_outputs out;
    double acc = 0.0, t0, t1;
    long k;
    size_t i, j;
    for (j = 0; j < (size_t)WMR_N_PARAMS - 1; ++j) {
        pr[j] = (wmr_real)tab[WMR_N_INPUTS + WMR_N_STATE + j];
    }
    p.omega_source = (int32_t)tab[WMR_N_INPUTS + WMR_N_STATE + WMR_N_PARAMS - 1];
    if (wmr_configure(&p, &c) != WMR_OK) {
        abort();
    }
    for (i = 0; i < BENCH_TABLE; ++i) {
        wmr_real *a = (wmr_real *)&ins[i], *b = (wmr_real *)&sts[i];
        for (j = 0; j < WMR_N_INPUTS; ++j) {
            a[j] = (wmr_real)tab[i * BENCH_COLS + j];
        }
        for (j = 0; j < WMR_N_STATE; ++j) {
            b[j] = (wmr_real)tab[i * BENCH_COLS + WMR_N_INPUTS + j];
        }
    }
    t0 = bench_now_ns();
    for (k = 0; k < n; ++k) {
        wmr_state s;
        i = (size_t)k & (BENCH_TABLE - 1);
        s = sts[i];
        acc += (double)wmr_step(&c, &ins[i], &s, &out) + (double)out.omega_L + (double)s.alpha;
    }
    t1 = bench_now_ns();
    bench_sink_step = acc;
    return (t1 - t0) / (double)n;
}
