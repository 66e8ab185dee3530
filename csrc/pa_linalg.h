/* pa_linalg.h — small dense linear algebra for the generated pyadapt kernels.
 *
 * Hand-written, robot-agnostic. Include it from a translation unit after defining
 *   typedef ... pa_real;        (double or float)
 *   #define PA_SQRT(x) ...      (sqrt or sqrtf)
 * All functions are static (one private copy per translation unit, so robots with different
 * real types link into one firmware), allocation-free, non-recursive, with loops bounded by n.
 * Matrices are row-major. The op counts reported by modelgen follow these loops exactly:
 *   pa_cholesky:        sum_j [2j + 2 + (n-1-j)(2j+1)]
 *   pa_cholesky_solve:  2 n^2 per right-hand-side column
 */
#ifndef PA_LINALG_H
#define PA_LINALG_H

/* In-place Cholesky factorisation A = L L^T of a symmetric positive definite n x n matrix.
 * Only the lower triangle of A is read; L overwrites it, except that the diagonal holds the
 * reciprocals 1/L_jj (the solves then multiply instead of divide). Returns 0, or -1 when a
 * pivot is not positive (or not finite): A is then not (numerically) positive definite. */
static int pa_cholesky(int n, pa_real A[])
{
    int i, j, k;
    for (j = 0; j < n; ++j) {
        pa_real s = A[j * n + j];
        pa_real d, inv;
        for (k = 0; k < j; ++k) {
            s -= A[j * n + k] * A[j * n + k];
        }
        if (!(s > 0) || !(s < PA_REAL_HUGE)) {
            return -1;
        }
        d = PA_SQRT(s);
        inv = 1 / d;
        A[j * n + j] = inv;
        for (i = j + 1; i < n; ++i) {
            pa_real t = A[i * n + j];
            for (k = 0; k < j; ++k) {
                t -= A[i * n + k] * A[j * n + k];
            }
            A[i * n + j] = t * inv;
        }
    }
    return 0;
}

/* Solve L L^T X = B in place for the n x m right-hand side B (row-major), with L from
 * pa_cholesky (reciprocal diagonal). */
static void pa_cholesky_solve(int n, const pa_real L[], int m, pa_real B[])
{
    /* row operations, columns innermost (contiguous); each element sees the same operations
     * in the same order as a column-by-column solve */
    int i, k, c;
    for (i = 0; i < n; ++i) {                /* forward: L y = b */
        pa_real *bi = B + i * m;
        for (k = 0; k < i; ++k) {
            const pa_real l = L[i * n + k];
            const pa_real *bk = B + k * m;
            for (c = 0; c < m; ++c) bi[c] -= l * bk[c];
        }
        for (c = 0; c < m; ++c) bi[c] *= L[i * n + i];
    }
    for (i = n - 1; i >= 0; --i) {           /* backward: L^T x = y */
        pa_real *bi = B + i * m;
        for (k = i + 1; k < n; ++k) {
            const pa_real l = L[k * n + i];
            const pa_real *bk = B + k * m;
            for (c = 0; c < m; ++c) bi[c] -= l * bk[c];
        }
        for (c = 0; c < m; ++c) bi[c] *= L[i * n + i];
    }
}

#endif /* PA_LINALG_H */
