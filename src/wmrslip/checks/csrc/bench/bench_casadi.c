/* Tight loops over the CasADi-generated functions of one law in
 * casadi_<law>.c: paper_form_<law>(inputs - 1, state, params) (the reference
 * heading as one angle) and same_form_<law>(inputs, state, params), each ->
 * (outputs, next_state); the sizes are BENCH_N_* (timing.h).
 * Compiled once per law with -DLAW=<law>. */
#include <math.h>
#include <string.h>

#include "timing.h"

#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)
#define PAPER CAT(paper_form_, LAW)
#define SAME CAT(same_form_, LAW)

typedef long long int casadi_int;
typedef double casadi_real;
int PAPER(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int SAME(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);

static double ins_paper[BENCH_TABLE][BENCH_N_INPUTS - 1], ins_same[BENCH_TABLE][BENCH_N_INPUTS],
    sts[BENCH_TABLE][BENCH_N_STATE];
static volatile double bench_sink_casadi;

typedef int (*casadi_fn)(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                         casadi_real *w, int mem);

static void load(const double *tab)
{
    size_t i;
    for (i = 0; i < BENCH_TABLE; ++i) {
        const double *row = tab + i * BENCH_COLS;
        memcpy(ins_same[i], row, sizeof ins_same[i]);
        /* paper form: the reference heading as an angle */
        ins_paper[i][0] = row[0];
        ins_paper[i][1] = row[1];
        ins_paper[i][2] = row[2];
        ins_paper[i][3] = row[3];
        ins_paper[i][4] = atan2(row[5], row[4]);
        ins_paper[i][5] = row[6];
        ins_paper[i][6] = row[7];
        ins_paper[i][7] = row[8];
        memcpy(sts[i], row + BENCH_N_INPUTS, sizeof sts[i]);
    }
}

static double run(casadi_fn f, const double *ins, size_t n_in, const double *params, long n)
{
    double out[BENCH_N_OUTPUTS], next[BENCH_N_STATE], s[BENCH_N_STATE], w[4096], acc = 0.0, t0,
        t1;
    casadi_int iw[64];
    const casadi_real *arg[3];
    casadi_real *res[2];
    long k;
    res[0] = out;
    res[1] = next;
    arg[2] = params;
    t0 = bench_now_ns();
    for (k = 0; k < n; ++k) {
        size_t i = (size_t)k & (BENCH_TABLE - 1);
        memcpy(s, sts[i], sizeof s);
        arg[0] = ins + i * n_in;
        arg[1] = s;
        f(arg, res, iw, w, 0);
        acc += out[0] + next[2];
    }
    t1 = bench_now_ns();
    bench_sink_casadi = acc;
    return (t1 - t0) / (double)n;
}

double CAT(bench_casadi_paper_, LAW)(const double *tab, long n)
{
    load(tab);
    return run(PAPER, &ins_paper[0][0], BENCH_N_INPUTS - 1, tab + BENCH_N_INPUTS + BENCH_N_STATE, n);
}

double CAT(bench_casadi_same_, LAW)(const double *tab, long n)
{
    load(tab);
    return run(SAME, &ins_same[0][0], BENCH_N_INPUTS, tab + BENCH_N_INPUTS + BENCH_N_STATE, n);
}
