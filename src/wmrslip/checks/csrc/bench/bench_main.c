/* make bench: one process, every timed function on the same table of closed-loop
 * samples; `bench TABLE REPEATS N` prints "name ns_per_step" per repeat,
 * interleaved; `bench TABLE 0 N name` runs one loop (for callgrind). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "timing.h"

/* BENCHES and N_BENCH: bench_list.c, written by codegen/bench.py. */

int main(int argc, char **argv)
{
    static double tab[BENCH_TABLE * BENCH_COLS];
    FILE *fh;
    long repeats, n, r;
    size_t b;
    if (argc < 4) {
        fprintf(stderr, "usage: bench TABLE REPEATS N [name]\n");
        return 2;
    }
    fh = fopen(argv[1], "rb");
    if (fh == NULL || fread(tab, sizeof tab, 1, fh) != 1) {
        fprintf(stderr, "bench: cannot read %s\n", argv[1]);
        return 2;
    }
    fclose(fh);
    repeats = atol(argv[2]);
    n = atol(argv[3]);
    if (repeats == 0) {
        for (b = 0; b < N_BENCH; ++b) {
            if (argc > 4 && strcmp(argv[4], BENCHES[b].name) == 0) {
                BENCHES[b].fn(tab, n);
                return 0;
            }
        }
        return 2;
    }
    for (b = 0; b < N_BENCH; ++b) {
        BENCHES[b].fn(tab, n / 10); /* warm-up */
    }
    for (r = 0; r < repeats; ++r) {
        for (b = 0; b < N_BENCH; ++b) {
            printf("%s %.3f\n", BENCHES[b].name, BENCHES[b].fn(tab, n));
        }
    }
    return 0;
}
