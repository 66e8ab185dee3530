/* pa_linalg.h — small dense linear algebra for the generated pyadapt kernels.
 *
 * Hand-written, robot-agnostic. Include it from a translation unit after defining
 *   typedef ... pa_real;        (double or float)
 *   #define PA_REAL_HUGE ...    (DBL_MAX or FLT_MAX)
 * All functions are static (one private copy per translation unit, so robots with different
 * real types link into one firmware), allocation-free, non-recursive, with loops bounded by n.
 * Matrices are row-major. The op counts reported by modelgen follow these loops exactly:
 *   pa_ldlt:        sum_j [2j + 1 + (n-1-j)(2j+1)]
 *   pa_ldlt_solve:  2 n^2 - n per right-hand-side column
 */
#ifndef PA_LINALG_H
#define PA_LINALG_H

/* The sizes are compile-time constants at the steps' calls (n = N of M, up to 8 unrolled in
 * full): GCC does not unroll the triangular loops by itself, and their loop overhead was half
 * of the factorisation's instructions (ur5: 454 -> 237 per call). Other compilers: plain
 * loops. -DPA_UNROLL= turns it off. */
#if !defined(PA_UNROLL) && defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 8
#define PA_UNROLL _Pragma("GCC unroll 8")
#endif
#ifndef PA_UNROLL
#define PA_UNROLL
#endif

/* C99's restrict; MSVC's C compiler spells it __restrict before /std:c11. */
#ifndef PA_RESTRICT
#if defined(_MSC_VER)
#define PA_RESTRICT __restrict
#else
#define PA_RESTRICT restrict
#endif
#endif

/* In-place LDL^T factorisation (square-root-free Cholesky) A = L D L^T of a symmetric positive
 * definite n x n matrix, L unit lower triangular. The pivots D_j are the squares of Cholesky's
 * diagonal, so the test is the same in exact arithmetic (rounding can move a nearly singular
 * matrix either way; a subnormal pivot, whose reciprocal overflows, fails), and no square root
 * lies on the chain from one column to the next (planar2's Lee-Khalil step: -18 % time against
 * Cholesky). Only the lower triangle of A is read. L overwrites it below the diagonal, the
 * diagonal holds 1/D_j (the solves multiply) and the upper triangle L_ij D_j (row j, column i:
 * the products the later columns use). Returns 0, or -1 when a pivot is not positive (or not
 * finite): A is then not (numerically) positive definite. */
static int pa_ldlt(int n, pa_real A[])
{
    int i, j, k;
    PA_UNROLL for (j = 0; j < n; ++j) {
        pa_real s = A[j * n + j];
        pa_real inv;
        PA_UNROLL for (k = 0; k < j; ++k) {
            s -= A[j * n + k] * A[k * n + j];      /* L_jk (L_jk D_k) */
        }
        inv = 1 / s;                               /* 1/D_j */
        if (!(inv > 0) || !(inv < PA_REAL_HUGE)) { /* D_j <= 0, NaN, infinite or subnormal */
            return -1;
        }
        A[j * n + j] = inv;
        PA_UNROLL for (i = j + 1; i < n; ++i) {
            pa_real t = A[i * n + j];
            PA_UNROLL for (k = 0; k < j; ++k) {
                t -= A[i * n + k] * A[k * n + j];
            }
            A[j * n + i] = t;                      /* L_ij D_j, upper triangle */
            A[i * n + j] = t * inv;                /* L_ij */
        }
    }
    return 0;
}

/* Solve L D L^T X = B in place for the n x m right-hand side B (row-major), with the factor of
 * pa_ldlt. L and B are distinct arrays (restrict: B's rows stay in registers instead of being
 * stored after every update). */
static void pa_ldlt_solve(int n, const pa_real *PA_RESTRICT L, int m, pa_real *PA_RESTRICT B)
{
    /* row operations, columns innermost (contiguous); each element sees the same operations
     * in the same order as a column-by-column solve */
    int i, k, c;
    PA_UNROLL for (i = 0; i < n; ++i) {      /* forward: L y = b (unit L) */
        pa_real *bi = B + i * m;
        PA_UNROLL for (k = 0; k < i; ++k) {
            const pa_real l = L[i * n + k];
            const pa_real *bk = B + k * m;
            for (c = 0; c < m; ++c) bi[c] -= l * bk[c];
        }
    }
    PA_UNROLL for (i = n - 1; i >= 0; --i) { /* backward: L^T x = D^-1 y */
        pa_real *bi = B + i * m;
        for (c = 0; c < m; ++c) bi[c] *= L[i * n + i];
        PA_UNROLL for (k = i + 1; k < n; ++k) {
            const pa_real l = L[k * n + i];
            const pa_real *bk = B + k * m;
            for (c = 0; c < m; ++c) bi[c] -= l * bk[c];
        }
    }
}

#endif /* PA_LINALG_H */
