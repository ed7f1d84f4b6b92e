/*
 * libFuzzer target for the generated wmr_step (double or float, chosen by
 * the include path). The first byte picks how the rest becomes structs:
 *   even: raw bytes (any bit pattern: NaN, inf, denormals, invalid ints);
 *   odd:  folded into the valid region (|x|, law mod 4, ...) so the fuzzer
 *         also reaches the arithmetic, not only the parameter check.
 * Aborts when the contract breaks: on error the state must be bit-identical
 * and the outputs zero; on success every output and next state is finite.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "wmr.h"

static void fold(wmr_params *p, wmr_inputs *in, wmr_state *s)
{
    wmr_real *r = (wmr_real *)p;
    size_t i;
    for (i = 0; i < (size_t)(WMR_N_PARAMS - 2); ++i) {
        r[i] = (wmr_real)fabs((double)r[i]);
    }
    p->law = (int32_t)((uint32_t)p->law % 4u);
    p->omega_source = (int32_t)((uint32_t)p->omega_source % 2u);
    if (p->a_max < p->a_min) {
        wmr_real t = p->a_max;
        p->a_max = p->a_min;
        p->a_min = t;
    }
    (void)in;
    (void)s;
}

static int all_finite(const wmr_real *x, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(x[i])) {
            return 0;
        }
    }
    return 1;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    wmr_params p;
    wmr_inputs in;
    wmr_state s, before;
    wmr_outputs out;
    int32_t status, check;
    if (size < 1 + sizeof p + sizeof in + sizeof s) {
        return 0;
    }
    memcpy(&p, data + 1, sizeof p);
    memcpy(&in, data + 1 + sizeof p, sizeof in);
    memcpy(&s, data + 1 + sizeof p + sizeof in, sizeof s);
    if (data[0] & 1u) {
        fold(&p, &in, &s);
    }
    before = s;
    check = wmr_params_check(&p);
    status = wmr_step(&p, &in, &s, &out);
    if (status != out.status) {
        abort();
    }
    if (status < 0) {
        const wmr_real *o = &out.omega_L;
        size_t i;
        if (memcmp(&before, &s, sizeof s) != 0) {
            abort(); /* state changed on error */
        }
        for (i = 0; i < (size_t)WMR_N_OUTPUTS; ++i) {
            if (o[i] != 0) {
                abort();
            }
        }
        if (check != 0 && status != WMR_ERR_PARAMS) {
            abort();
        }
    } else {
        /* success implies valid params and finite in/out/state */
        if (check != 0 || !all_finite(&in.X, (size_t)WMR_N_INPUTS)) {
            abort();
        }
        if (!all_finite(&out.omega_L, (size_t)WMR_N_OUTPUTS) ||
            !all_finite(&s.a_hat_L, (size_t)WMR_N_STATE)) {
            abort(); /* non-finite output for finite, valid arguments */
        }
    }
    if (check == 0 && all_finite(&in.X, (size_t)WMR_N_INPUTS) &&
        all_finite(&before.a_hat_L, (size_t)WMR_N_STATE) &&
        (status == WMR_ERR_PARAMS || status == WMR_ERR_INPUT || status == WMR_ERR_STATE)) {
        abort();
    }
    return 0;
}
