/* kernel_bench.c — calls one generated model kernel, for `pyadapt bench --against pinocchio`.
 *
 * Built per robot and kernel by pyadapt/native/pinbench.py with
 *   -DMODEL_HEADER='"<name>_model.h"' -DKERNEL_CALL='<name>_<kernel>(A(0), A(1), ...)'
 *   -DNARGS=<number of array arguments> -DBUFLEN=<doubles per argument>
 * and linked with the robot's <name>_model.c. Usage: kernel_bench INPUTS COUNT CALLS
 * INPUTS holds COUNT rows of NARGS * BUFLEN doubles (one input set per row: the inputs of the
 * kernel at their positions, room for the outputs, which overwrite their own slots). The
 * kernel is called CALLS times on row k % COUNT at call k, in place (no copies); prints the wall time per call in ns and a checksum of the outputs (so
 * the calls cannot be optimised away). With CALLS = 0 the program does everything but the
 * calls: the difference of two callgrind counts is the kernel's instructions per call. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include MODEL_HEADER

static double *rows;
static double *row;     /* the current input set; the kernel's outputs overwrite their slots */

#define A(j) (row + (j) * BUFLEN)

int main(int argc, char **argv)
{
    long count, calls, k;
    FILE *fh;
    struct timespec t0, t1;
    double sum = 0.0;
    if (argc != 4) {
        fprintf(stderr, "usage: %s INPUTS COUNT CALLS\n", argv[0]);
        return 2;
    }
    count = atol(argv[2]);
    calls = atol(argv[3]);
    rows = malloc(sizeof(double) * (size_t)count * NARGS * BUFLEN);
    fh = fopen(argv[1], "rb");
    if (rows == NULL || fh == NULL
        || fread(rows, sizeof(double) * NARGS * BUFLEN, (size_t)count, fh) != (size_t)count) {
        fprintf(stderr, "%s: cannot read %ld input rows\n", argv[1], count);
        return 2;
    }
    fclose(fh);
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (k = 0; k < calls; ++k) {
        row = rows + (size_t)(k % count) * NARGS * BUFLEN;
        KERNEL_CALL;
        sum += row[(NARGS - 1) * BUFLEN];
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%.3f %.17g\n", calls ? ((double)(t1.tv_sec - t0.tv_sec) * 1e9
                                    + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)calls : 0.0,
           sum);
    free(rows);
    return 0;
}
