/*
 * Processor-in-the-loop replay, the same source on the host and on the
 * target: read a parameter set, wmr_init's arguments and a sequence of
 * wmr_inputs; run wmr_configure, wmr_init and wmr_step on each; write, per
 * step, the outputs and the state after it. File I/O goes through pil_io.h
 * (stdio on the host, semihosting on the target). Compiled with -std=c99,
 * which turns off contraction into fused multiply-add on both.
 *
 * Input file:  wmr_params, 5 x wmr_real (X0 Y0 heading_guess a_hat_L0
 *              a_hat_R0), the state to start from (the host's wmr_init
 *              result: wmr_init calls cos/sin, which are the platform's
 *              libm and need not agree to the last bit), int32_t n,
 *              n x wmr_inputs.
 * Output file: int32_t configure status, int32_t init status, the state
 *              wmr_init gave here, then n x (wmr_outputs, wmr_state).
 */
#include <stdint.h>

#include "pil_io.h"
#include "wmr.h"

#define CHUNK 64

static wmr_inputs ins[CHUNK];
static struct {
    wmr_outputs out;
    wmr_state state;
} recs[CHUNK];

int pil_main(void)
{
    wmr_params p;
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
    if (pil_write(out, head, sizeof head) != 0 || pil_write(out, &s_init, sizeof s_init) != 0) {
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
        }
        if (pil_write(out, recs, (unsigned)m * sizeof recs[0]) != 0) {
            return 4;
        }
        done += m;
    }
    pil_close(in);
    pil_close(out);
    return 0;
}
