/* Shared by the benchmark translation units (not part of the generated C). */
#ifndef BENCH_TIMING_H
#define BENCH_TIMING_H
#if defined(__GNUC__)
#define inline __inline__
#endif
#include <stddef.h>
#include <time.h>

#define BENCH_TABLE 1024 /* rows cycled through; a power of two */
#define BENCH_COLS 31    /* inputs 9, state 6, params 16 (ints as doubles) */

static inline double bench_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

/* Per variant: ns per step over n steps (rows of tab cycled), or the
 * instruction-count loop when ns is not wanted. */
double bench_wmr_double(const double *tab, long n);
double bench_wmr_float(const double *tab, long n);
double bench_casadi_paper(const double *tab, long n);
double bench_casadi_same(const double *tab, long n);
#endif
