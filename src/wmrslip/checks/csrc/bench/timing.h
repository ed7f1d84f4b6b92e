/* Shared by the benchmark translation units (not part of the generated C). */
#ifndef BENCH_TIMING_H
#define BENCH_TIMING_H
#if defined(__GNUC__)
#define inline __inline__
#endif
#include <stddef.h>
#include <time.h>

#define BENCH_TABLE 1024 /* rows cycled through; a power of two */
/* The step's sizes come from bench.py (-DBENCH_N_INPUTS=... etc.), which
 * reads them from the design: a row is inputs, state, params (ints as
 * doubles). */
#define BENCH_COLS (BENCH_N_INPUTS + BENCH_N_STATE + BENCH_N_PARAMS)

static inline double bench_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

/* One timed function: ns per step over n steps (rows of tab cycled). */
typedef double (*bench_fn)(const double *, long);
typedef struct {
    const char *name;
    bench_fn fn;
} bench_entry;
extern const bench_entry BENCHES[];
extern const size_t N_BENCH;
#endif
