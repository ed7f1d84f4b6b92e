/* The generated wmr_ekf.c as the EKF replay compiles it: one translation
 * unit whose sinf and cosf are pil_sinf and pil_cosf (pil_libm.h), with
 * nothing else changed. A macro rather than a linker wrap, so that the
 * compiler cannot merge a sinf and a cosf of one argument into a sincosf
 * call that no wrap would see. <math.h> first, so that its declarations
 * keep their names (its include guard makes wmr_ekf.c's own include a
 * no-op). */
#include <math.h>

#include "pil_libm.h"
#define sinf pil_sinf
#define cosf pil_cosf
#include "wmr_ekf.c"
