/* The PIL replay of the EKF: its calls of libm's sinf and cosf go through
 * pil_sinf and pil_cosf (pil_libm.c), which the replay's translation unit
 * of the generated wmr_ekf.c (ekf_unit.c) names in their place.
 * Newlib's and glibc's sinf/cosf need not agree to the last bit; the
 * replay gives the target the host's results, so that what is compared
 * bit for bit is the step's own arithmetic, and records the target's own
 * results, so that the two libms' difference is measured beside it. */
#ifndef PIL_LIBM_H
#define PIL_LIBM_H
#include <stdint.h>

float pil_sinf(float x);
float pil_cosf(float x);
/* Record (host: no "pil_libm.bin" to read; writes it) or replay (target:
 * reads the host's "pil_libm.bin", writes its own results to
 * "pil_libm_own.bin"); 0, or nonzero when a file does not open. */
int pil_libm_begin(void);
/* Flush; the number of calls, and of calls whose function or argument
 * differed from the host's record (replay; their own result was used). */
int pil_libm_end(int32_t *calls, int32_t *differing);
#endif
