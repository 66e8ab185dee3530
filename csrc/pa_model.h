/* pa_model.h — the algorithm half of the generated EKF model kernels.
 *
 * Hand-written, robot-agnostic; included by each generated <name>_model.c (after pa_real,
 * PA_SQRT and PA_REAL_HUGE are defined). The generated kernels hold only expressions: they
 * write the lower triangle of M(q) into L, tau - C qd - G into the acceleration buffer and,
 * for the Jacobian kernels, -[dr/dq, dr/dqd, Y] into J (r = M qdd + C qd + G). Factorising,
 * solving, the NaN policy and the assembly of f, F and Gw are here, once for every robot.
 * Sizes are passed as arguments (compile-time constants at every call, so they fold).
 *
 * NaN policy: when M(q) is not numerically positive definite, every output of the kernel is
 * NaN, so a caller that checks its results for finiteness cannot use a wrong model silently.
 */
#ifndef PA_MODEL_H
#define PA_MODEL_H

#include <math.h>
#include "pa_linalg.h"

/* Eq. (19): factorise L = M in place and solve acc <- M^-1 acc; -1 (nothing solved) when M
 * is not positive definite. */
static int pa_model_solve(int n, pa_real L[], pa_real acc[])
{
    if (pa_ldlt(n, L) != 0) return -1;
    pa_ldlt_solve(n, L, 1, acc);
    return 0;
}

static void pa_model_nan(pa_real a[], int count)
{
    int i;
    for (i = 0; i < count; ++i) a[i] = (pa_real)NAN;
}

/* f = [qd, qdd, 0] of Eqs. (18)-(20) (x = [q, qd, theta], NX = nx). */
static void pa_model_f(int n, int nx, const pa_real x[], const pa_real qdd[], pa_real f[])
{
    int i;
    for (i = 0; i < n; ++i) {
        f[i] = x[n + i];                     /* Eq. (18) */
        f[n + i] = qdd[i];
    }
    for (i = 2 * n; i < nx; ++i) f[i] = 0;
}

/* F = df/dx = [[0, I, 0], [M^-1 J], [0, 0, 0]], dense nx x nx; J (n x nx) is solved in place. */
static void pa_model_jacobian(int n, int nx, const pa_real L[], pa_real J[], pa_real F[])
{
    int i, j;
    pa_ldlt_solve(n, L, nx, J);
    for (i = 0; i < nx * nx; ++i) F[i] = 0;
    for (i = 0; i < n; ++i) {
        F[i * nx + n + i] = 1;               /* d qdot / d qd = I */
        for (j = 0; j < nx; ++j) F[(n + i) * nx + j] = J[i * nx + j];
    }
}

/* Minv = M^-1 from the factor L of pa_ldlt (n x n). */
static void pa_model_inverse(int n, const pa_real L[], pa_real Minv[])
{
    int i;
    for (i = 0; i < n * n; ++i) Minv[i] = 0;
    for (i = 0; i < n; ++i) Minv[i * n + i] = 1;
    pa_ldlt_solve(n, L, n, Minv);
}

/* The non-constant blocks of the EKF step: Fa <- M^-1 Fa (the n dense rows of F), qdd = acc,
 * and Minv = M^-1 (the block of Gw, Eq. (21)). */
static void pa_model_blocks(int n, int nx, const pa_real L[], const pa_real acc[], pa_real qdd[],
                            pa_real Fa[], pa_real Minv[])
{
    int i;
    pa_ldlt_solve(n, L, nx, Fa);             /* Fa = d qdd / dx */
    for (i = 0; i < n; ++i) qdd[i] = acc[i];
    pa_model_inverse(n, L, Minv);
}

/* Eq. (21): Gw = [[0, 0], [M^-1, 0], [0, I]] (nx x nw, nw = n + p), L factorised; Minv is
 * n x n scratch. */
static void pa_model_noise_input(int n, int nx, int nw, const pa_real L[], pa_real Minv[],
                                 pa_real Gw[])
{
    int i, j;
    pa_model_inverse(n, L, Minv);
    for (i = 0; i < nx * nw; ++i) Gw[i] = 0;
    for (i = 0; i < n; ++i)
        for (j = 0; j < n; ++j) Gw[(n + i) * nw + j] = Minv[i * n + j];
    for (i = 0; i < nw - n; ++i) Gw[(2 * n + i) * nw + n + i] = 1;
}

#endif /* PA_MODEL_H */
