/* pil_libm.h: sinf and cosf recorded on the host, replayed on the target.
 * A record is (function, argument bits, result bits), three uint32_t;
 * records move in chunks, as the replay's inputs do. */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "pil_io.h"
#include "pil_libm.h"

#define LIBM_CHUNK 64

typedef struct {
    uint32_t fn; /* 0: sinf, 1: cosf */
    uint32_t arg;
    uint32_t result;
} libm_record;

static libm_record chunk[LIBM_CHUNK], own[LIBM_CHUNK];
static int fd_in = -1, fd_out = -1, replaying, failed;
static int32_t used, avail, calls, differing;

static uint32_t bits(float x)
{
    uint32_t u;
    memcpy(&u, &x, sizeof u);
    return u;
}

static float from_bits(uint32_t u)
{
    float x;
    memcpy(&x, &u, sizeof x);
    return x;
}

int pil_libm_begin(void)
{
    fd_in = pil_open("pil_libm.bin", 0);
    replaying = fd_in >= 0;
    fd_out = pil_open(replaying ? "pil_libm_own.bin" : "pil_libm.bin", 1);
    used = avail = calls = differing = failed = 0;
    return fd_out < 0;
}

static void flush(void)
{
    if (used > 0 && pil_write(fd_out, own, (unsigned)used * sizeof own[0]) != 0) {
        failed = 1;
    }
    used = 0;
}

static float call(uint32_t fn, float x)
{
    const float mine = fn == 0u ? sinf(x) : cosf(x);
    float result = mine;
    if (used == LIBM_CHUNK) {
        flush();
    }
    if (replaying && used == 0) { /* the next chunk of the host's records */
        /* the host's file is padded to whole chunks (pil_target.py) */
        avail = pil_read(fd_in, chunk, sizeof chunk) == 0 ? LIBM_CHUNK : 0;
    }
    if (replaying) {
        if (used < avail && chunk[used].fn == fn && chunk[used].arg == bits(x)) {
            result = from_bits(chunk[used].result);
        } else {
            ++differing;
        }
    }
    own[used].fn = fn;
    own[used].arg = bits(x);
    own[used].result = bits(mine);
    ++used;
    ++calls;
    return result;
}

float pil_sinf(float x)
{
    return call(0u, x);
}

float pil_cosf(float x)
{
    return call(1u, x);
}

int pil_libm_end(int32_t *n, int32_t *n_differing)
{
    flush();
    if (replaying) {
        pil_close(fd_in);
    }
    pil_close(fd_out);
    *n = calls;
    *n_differing = differing;
    return failed;
}
