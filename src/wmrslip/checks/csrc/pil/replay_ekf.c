/*
 * Processor-in-the-loop replay of the generated EKF (wmr_ekf.h), the same
 * source on the host and on the target: read the filter's parameters, the
 * state to start from and a sequence of wmr_ekf_inputs; run
 * wmr_ekf_configure and wmr_ekf_step on each; write, per step, the outputs
 * and the state after it. sinf and cosf go through pil_libm.h: recorded on
 * the host, the host's results replayed on the target.
 *
 * Input file:  wmr_ekf_params, wmr_ekf_state, int32_t n, n x wmr_ekf_inputs.
 * Output file: int32_t configure status, wmr_ekf_params_default's
 *              parameters, n x (wmr_ekf_outputs, wmr_ekf_state), then
 *              int32_t libm calls, int32_t calls whose argument differed
 *              from the host's.
 */
#include <stdint.h>

#include "pil_io.h"
#include "pil_libm.h"
#include "wmr_ekf.h"

#define CHUNK 64

static wmr_ekf_inputs ins[CHUNK];
static struct {
    wmr_ekf_outputs out;
    wmr_ekf_state state;
} recs[CHUNK];

int pil_main(void)
{
    wmr_ekf_params p, defaults;
    wmr_ekf_config c;
    wmr_ekf_state s;
    int32_t n, done = 0, status, libm[2];
    int in = pil_open("pil_ekf_in.bin", 0), out = pil_open("pil_ekf_out.bin", 1);
    if (in < 0 || out < 0 || pil_libm_begin() != 0) {
        return 2;
    }
    if (pil_read(in, &p, sizeof p) != 0 || pil_read(in, &s, sizeof s) != 0 ||
        pil_read(in, &n, sizeof n) != 0) {
        return 3;
    }
    status = wmr_ekf_configure(&p, &c);
    wmr_ekf_params_default(&defaults);
    if (pil_write(out, &status, sizeof status) != 0 ||
        pil_write(out, &defaults, sizeof defaults) != 0) {
        return 4;
    }
    if (status != WMR_EKF_OK) {
        return 5;
    }
    while (done < n) {
        int32_t k, m = n - done < CHUNK ? n - done : CHUNK;
        if (pil_read(in, ins, (unsigned)m * sizeof ins[0]) != 0) {
            return 3;
        }
        for (k = 0; k < m; ++k) {
            (void)wmr_ekf_step(&c, &ins[k], &s, &recs[k].out);
            recs[k].state = s;
        }
        if (pil_write(out, recs, (unsigned)m * sizeof recs[0]) != 0) {
            return 4;
        }
        done += m;
    }
    if (pil_libm_end(&libm[0], &libm[1]) != 0 || pil_write(out, libm, sizeof libm) != 0) {
        return 4;
    }
    pil_close(in);
    pil_close(out);
    return 0;
}
