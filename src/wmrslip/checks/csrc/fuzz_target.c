/*
 * libFuzzer target for one build of the generated step (double or float,
 * chosen by the include path): wmr_configure on fuzzed parameters, then
 * wmr_step on fuzzed inputs and state. The first byte picks how the rest
 * becomes structs:
 *   bit 0: parameters folded into the valid region (finite, positive,
 *          omega_source mod 2, a_min <= a_max) so the fuzzer reaches the step;
 *   bit 1: inputs and state folded into finite values in [-10, 10) (a fix
 *          or none, its age in [0, 1));
 *   otherwise raw bytes (any bit pattern: NaN, inf, denormals, invalid ints).
 * Aborts when the contract breaks: a rejected configuration leaves *c
 * bit-identical; on a step error the state must be bit-identical and the
 * outputs zero; on success every output and next state is finite, and so
 * were the inputs and the state, and the fix age >= 0 (the step checks them
 * only on its cold path: an invalid one must still be reported), the heading estimate
 * (30) is a unit vector, and a wheel limit holds exactly. wmr_shift_origin
 * on the same state (dX, dY = the reference position) reports a non-finite
 * argument or state as such and leaves the state as it was on any error.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "wmr.h"

/* A finite value in [lo, lo + span): finite x folded, anything else lo. */
static wmr_real into(wmr_real x, double lo, double span)
{
    const double a = fabs((double)x);
    return (wmr_real)(isfinite(a) ? lo + fmod(a, span) : lo);
}

static void fold_params(wmr_params *p)
{
    wmr_real *r = (wmr_real *)p;
    size_t i;
    for (i = 0; i < (size_t)(WMR_N_PARAMS - 1); ++i) {
        r[i] = into(r[i], 1e-3, 100.0);
    }
    p->omega_source = (int32_t)((uint32_t)p->omega_source % 2u);
    p->epsilon = into(p->epsilon, 1e-6, 0.5); /* its range: below 1 (27) */
    if (p->a_max < p->a_min) {
        wmr_real t = p->a_max;
        p->a_max = p->a_min;
        p->a_min = t;
    }
}

static void fold_signals(wmr_inputs *in, wmr_state *s)
{
    wmr_real *a = (wmr_real *)in, *b = (wmr_real *)s;
    size_t i;
    for (i = 0; i < (size_t)WMR_N_INPUTS; ++i) {
        a[i] = into(a[i], -10.0, 20.0);
    }
    for (i = 0; i < (size_t)WMR_N_STATE; ++i) {
        b[i] = into(b[i], -10.0, 20.0);
    }
    in->fix_valid = (in->fix_valid < 0) ? 0 : 1; /* a fix or none */
    in->fix_age = into(in->fix_age, 0.0, 1.0);    /* its domain: >= 0 */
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

/* The inputs the step must accept: finite, and a fix age >= 0. */
static int inputs_valid(const wmr_inputs *in)
{
    return all_finite(&in->X, (size_t)WMR_N_INPUTS) && (in->fix_age >= 0);
}

/* wmr_shift_origin's contract on a copy of *s. */
static void check_shift(const wmr_config *c, const wmr_inputs *in, const wmr_state *s)
{
    wmr_state t = *s;
    const int args_finite = isfinite(in->x_ref) && isfinite(in->y_ref);
    const int32_t status = wmr_shift_origin(c, in->x_ref, in->y_ref, &t);
    if (status < 0 && memcmp(&t, s, sizeof t) != 0) {
        abort(); /* state changed on error */
    }
    if (!args_finite && status != WMR_ERR_INPUT) {
        abort();
    }
    if (args_finite && !all_finite(&s->a_hat_L, (size_t)WMR_N_STATE) &&
        status != WMR_ERR_STATE) {
        abort(); /* a non-finite state must be reported as such */
    }
    if (status == WMR_OK && !all_finite(&t.a_hat_L, (size_t)WMR_N_STATE)) {
        abort();
    }
    if (status != WMR_OK && status != WMR_ERR_INPUT && status != WMR_ERR_STATE &&
        status != WMR_ERR_OUTPUT) {
        abort(); /* not a status the header lists for it */
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    wmr_params p;
    wmr_config c, c_before;
    wmr_inputs in;
    wmr_state s, before;
    wmr_outputs out;
    int32_t status;
    if (size < 1 + sizeof p + sizeof in + sizeof s) {
        return 0;
    }
    memcpy(&p, data + 1, sizeof p);
    memcpy(&in, data + 1 + sizeof p, sizeof in);
    memcpy(&s, data + 1 + sizeof p + sizeof in, sizeof s);
    if ((data[0] & 1u) != 0u) {
        fold_params(&p);
    }
    if ((data[0] & 2u) != 0u) {
        fold_signals(&in, &s); /* then only overflow or the guard can fail */
    }
    before = s;
    memset(&c, 0xA5, sizeof c);
    c_before = c;
    if (wmr_configure(&p, &c) != WMR_OK) {
        if (memcmp(&c, &c_before, sizeof c) != 0) {
            abort(); /* config changed on a rejected configuration */
        }
        return 0;
    }
    check_shift(&c, &in, &s);
    status = wmr_step(&c, &in, &s, &out);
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
    } else {
        /* success implies finite inputs and state, and finite results */
        if (!inputs_valid(&in) || !all_finite(&before.a_hat_L, (size_t)WMR_N_STATE)) {
            abort(); /* an invalid input or a non-finite state was not reported */
        }
        if (!all_finite(&out.omega_L, (size_t)WMR_N_OUTPUTS) ||
            !all_finite(&s.a_hat_L, (size_t)WMR_N_STATE)) {
            abort(); /* non-finite output for finite, valid arguments */
        }
        {
            const double n2 = ((double)out.cos_theta_hat * (double)out.cos_theta_hat) +
                              ((double)out.sin_theta_hat * (double)out.sin_theta_hat);
            const double ulp = (sizeof(wmr_real) == sizeof(float)) ? (double)FLT_EPSILON
                                                                    : DBL_EPSILON;
            if (fabs(n2 - 1.0) > 16.0 * ulp) {
                abort(); /* (30): z_hat / |z_hat| is a unit vector */
            }
        }
        if (p.wheel_limit > 0 &&
            (fabs(out.omega_L) > p.wheel_limit || fabs(out.omega_R) > p.wheel_limit)) {
            abort(); /* a wheel command beyond the limit */
        }
        if ((status & WMR_FLAG_LIMITED) != 0 && !(p.wheel_limit > 0)) {
            abort(); /* limited without a limit */
        }
    }
    if (inputs_valid(&in) && all_finite(&before.a_hat_L, (size_t)WMR_N_STATE) &&
        (status == WMR_ERR_INPUT || status == WMR_ERR_STATE)) {
        abort(); /* an input or state error for valid inputs and a finite state */
    }
    if (!inputs_valid(&in) && status != WMR_ERR_INPUT) {
        abort(); /* an invalid input must be reported as such */
    }
    if (inputs_valid(&in) &&
        !all_finite(&before.a_hat_L, (size_t)WMR_N_STATE) && status != WMR_ERR_STATE) {
        abort(); /* a non-finite state must be reported as such */
    }
    return 0;
}
