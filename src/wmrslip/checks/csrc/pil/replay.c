/*
 * Processor-in-the-loop replay, the same source on the host and on the
 * target: read a parameter set, wmr_init's arguments and a sequence of
 * wmr_inputs; run wmr_configure, wmr_init and wmr_step on each; write, per
 * step, the outputs, the state after it and the display angles
 * (wmr_heading, wmr_e3). Then the probes: each a state, inputs, a shift
 * and init arguments, run through wmr_init, wmr_shift_origin and wmr_step
 * (with its angles) on their own, so that every exported function runs on
 * the target over the domain the host chose. File I/O goes through
 * pil_io.h (stdio on the host, semihosting on the target). Compiled with
 * -std=c99, which turns off contraction into fused multiply-add on both.
 *
 * Input file:  wmr_params, 5 x wmr_real (X0 Y0 heading_guess a_hat_L0
 *              a_hat_R0), the state to start from (the host's wmr_init
 *              result: wmr_init calls cos/sin, which are the platform's
 *              libm and need not agree to the last bit), int32_t n,
 *              n x wmr_inputs, int32_t m, m x probe.
 * Output file: int32_t configure status, int32_t init status, the state
 *              wmr_init gave here, wmr_params_default's parameters, then
 *              n x (wmr_outputs, wmr_state, 2 x wmr_real angles), then
 *              m x probe result.
 */
#include <stdint.h>

#include "pil_io.h"
#include "wmr.h"

#define CHUNK 64

typedef struct {
    wmr_state state;
    wmr_inputs in;
    wmr_real shift[2];  /* dX, dY for wmr_shift_origin(state) */
    wmr_real init[3];   /* X0, Y0, heading_guess for wmr_init */
} probe;

typedef struct {
    int32_t status[3];  /* wmr_init, wmr_shift_origin, wmr_step */
    wmr_state init;     /* wmr_init's state */
    wmr_state shifted;  /* the probe's state after wmr_shift_origin */
    wmr_outputs out;    /* wmr_step on the probe's state and inputs */
    wmr_state stepped;
    wmr_real angles[2]; /* wmr_heading, wmr_e3 of out */
} probe_result;

static wmr_inputs ins[CHUNK];
static struct {
    wmr_outputs out;
    wmr_state state;
    wmr_real angles[2];
} recs[CHUNK];
static probe pr;
static probe_result res;

static int run_probes(int in, int out, const wmr_config *c)
{
    int32_t m, k;
    if (pil_read(in, &m, sizeof m) != 0) {
        return 3;
    }
    for (k = 0; k < m; ++k) {
        if (pil_read(in, &pr, sizeof pr) != 0) {
            return 3;
        }
        res.init = pr.state;
        res.status[0] = wmr_init(c, pr.init[0], pr.init[1], pr.init[2], (wmr_real)1,
                                 (wmr_real)1, &res.init);
        res.shifted = pr.state;
        res.status[1] = wmr_shift_origin(c, pr.shift[0], pr.shift[1], &res.shifted);
        res.stepped = pr.state;
        res.status[2] = wmr_step(c, &pr.in, &res.stepped, &res.out);
        res.angles[0] = wmr_heading(&res.out);
        res.angles[1] = wmr_e3(&res.out);
        if (pil_write(out, &res, sizeof res) != 0) {
            return 4;
        }
    }
    return 0;
}

int pil_main(void)
{
    wmr_params p, defaults;
    wmr_config c;
    wmr_state s, s_init;
    wmr_real init[5];
    int32_t n, done = 0, head[2];
    int in = pil_open("pil_in.bin", 0), out = pil_open("pil_out.bin", 1);
    if (in < 0 || out < 0) {
        return 2;
    }
    if (pil_read(in, &p, sizeof p) != 0 || pil_read(in, init, sizeof init) != 0 ||
        pil_read(in, &s, sizeof s) != 0 || pil_read(in, &n, sizeof n) != 0) {
        return 3;
    }
    head[0] = wmr_configure(&p, &c);
    s_init = s;
    head[1] = head[0] == WMR_OK
                  ? wmr_init(&c, init[0], init[1], init[2], init[3], init[4], &s_init)
                  : WMR_ERR_INPUT;
    wmr_params_default(&defaults);
    if (pil_write(out, head, sizeof head) != 0 || pil_write(out, &s_init, sizeof s_init) != 0 ||
        pil_write(out, &defaults, sizeof defaults) != 0) {
        return 4;
    }
    if (head[0] != WMR_OK || head[1] != WMR_OK) {
        return 5;
    }
    while (done < n) {
        int32_t k, m = n - done < CHUNK ? n - done : CHUNK;
        if (pil_read(in, ins, (unsigned)m * sizeof ins[0]) != 0) {
            return 3;
        }
        for (k = 0; k < m; ++k) {
            (void)wmr_step(&c, &ins[k], &s, &recs[k].out);
            recs[k].state = s;
            recs[k].angles[0] = wmr_heading(&recs[k].out);
            recs[k].angles[1] = wmr_e3(&recs[k].out);
        }
        if (pil_write(out, recs, (unsigned)m * sizeof recs[0]) != 0) {
            return 4;
        }
        done += m;
    }
    {
        const int status = run_probes(in, out, &c);
        if (status != 0) {
            return status;
        }
    }
    pil_close(in);
    pil_close(out);
    return 0;
}
