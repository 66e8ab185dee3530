/* pa_physical.h — physically consistent estimates (`parameters = "physical"`), the C twin of
 * modelgen/physical.py (the method and its reasons are documented there).
 *
 * Compiled only when the generated glue defines PA_PHYSICAL together with
 *   PA_PHYS_LINKS, pa_phys_at[], pa_phys_eps[], pa_phys_mass_min[]  (one entry per body)
 *   PA_PHYS_NONNEG, pa_phys_nonneg[]                              (the extras, >= 0)
 * Each body's 10 standard parameters (m, mx, my, mz, ixx, ixy, iyy, ixz, iyz, izz) start at
 * theta[pa_phys_at[b]]; its pseudo-inertia J = [[tr(I)/2 1 - I, h], [h^T, m]] is kept with
 * eigenvalues >= eps_b and m >= mass_min_b. No heap; every loop is bounded (4x4, PA_PHYS_SWEEPS
 * cyclic Jacobi sweeps).
 */
#ifdef PA_PHYSICAL

#define PA_PHYS_SWEEPS 8

static void phys_pseudo(const pa_real pi[], pa_real J[16])
{
    const pa_real half_tr = PA_R(0.5) * (pi[4] + pi[6] + pi[9]);
    J[0] = half_tr - pi[4]; J[1] = -pi[5];          J[2] = -pi[7];          J[3] = pi[1];
    J[4] = -pi[5];          J[5] = half_tr - pi[6]; J[6] = -pi[8];          J[7] = pi[2];
    J[8] = -pi[7];          J[9] = -pi[8];          J[10] = half_tr - pi[9]; J[11] = pi[3];
    J[12] = pi[1];          J[13] = pi[2];          J[14] = pi[3];          J[15] = pi[0];
}

/* standard parameters from J: I = tr(Sigma) 1 - Sigma */
static void phys_standard(const pa_real J[16], pa_real pi[])
{
    const pa_real tr = J[0] + J[5] + J[10];
    pi[0] = J[15];
    pi[1] = PA_R(0.5) * (J[3] + J[12]);
    pi[2] = PA_R(0.5) * (J[7] + J[13]);
    pi[3] = PA_R(0.5) * (J[11] + J[14]);
    pi[4] = tr - J[0];
    pi[5] = -PA_R(0.5) * (J[1] + J[4]);
    pi[6] = tr - J[5];
    pi[7] = -PA_R(0.5) * (J[2] + J[8]);
    pi[8] = -PA_R(0.5) * (J[6] + J[9]);
    pi[9] = tr - J[10];
}

/* inside the hysteresis band: J - eps/2 1 positive definite (LDL^T pivots) and m >= mass_min */
static int phys_body_ok(const pa_real pi[], pa_real eps, pa_real mass_min)
{
    pa_real J[16];
    int a;
    if (!(pi[0] >= mass_min)) return 0;
    phys_pseudo(pi, J);
    for (a = 0; a < 4; ++a) J[5 * a] -= PA_R(0.5) * eps;
    return pa_ldlt(4, J) == 0;
}

/* A = V diag(lam) V^T by cyclic Jacobi rotations (A is overwritten; V row-major) */
static void phys_eigen(pa_real A[16], pa_real V[16], pa_real lam[4])
{
    int s, p, q, k;
    for (k = 0; k < 16; ++k) V[k] = (k % 5 == 0) ? PA_R(1.0) : PA_R(0.0);
    for (s = 0; s < PA_PHYS_SWEEPS; ++s)
        for (p = 0; p < 3; ++p)
            for (q = p + 1; q < 4; ++q) {
                const pa_real apq = A[4 * p + q];
                pa_real tau, t, c, sn;
                if (!(apq < 0) && !(apq > 0)) continue;      /* already zero */
                tau = (A[4 * q + q] - A[4 * p + p]) / (2 * apq);
                t = (tau >= 0 ? PA_R(1.0) : PA_R(-1.0))
                    / ((tau < 0 ? -tau : tau) + PA_SQRT(1 + tau * tau));
                c = 1 / PA_SQRT(1 + t * t);
                sn = t * c;
                for (k = 0; k < 4; ++k) {                    /* A := A G (columns p, q) */
                    const pa_real akp = A[4 * k + p], akq = A[4 * k + q];
                    A[4 * k + p] = c * akp - sn * akq;
                    A[4 * k + q] = sn * akp + c * akq;
                }
                for (k = 0; k < 4; ++k) {                    /* A := G^T A (rows p, q) */
                    const pa_real apk = A[4 * p + k], aqk = A[4 * q + k];
                    A[4 * p + k] = c * apk - sn * aqk;
                    A[4 * q + k] = sn * apk + c * aqk;
                }
                A[4 * p + q] = A[4 * q + p] = PA_R(0.0);
                for (k = 0; k < 4; ++k) {                    /* V := V G */
                    const pa_real vkp = V[4 * k + p], vkq = V[4 * k + q];
                    V[4 * k + p] = c * vkp - sn * vkq;
                    V[4 * k + q] = sn * vkp + c * vkq;
                }
            }
    for (k = 0; k < 4; ++k) lam[k] = A[5 * k];
}

/* Project theta onto the consistent set: per body eigenvalues of J clipped at eps, then the mass
 * floor; the extras clipped at 0. Returns the number of bodies projected. */
static int phys_project(pa_real theta[])
{
    int b, a, c, k, count = 0;
    for (b = 0; b < PA_PHYS_LINKS; ++b) {
        pa_real *pi = theta + pa_phys_at[b];
        pa_real J[16], V[16], lam[4];
        const pa_real eps = pa_phys_eps[b];
        int finite = 1;
        for (k = 0; k < 10; ++k) finite = finite && isfinite(pi[k]);
        if (!finite || phys_body_ok(pi, eps, pa_phys_mass_min[b])) continue;
        phys_pseudo(pi, J);
        phys_eigen(J, V, lam);
        for (k = 0; k < 4; ++k) if (!(lam[k] >= eps)) lam[k] = eps;
        for (a = 0; a < 4; ++a)
            for (c = 0; c < 4; ++c) {
                pa_real s = PA_R(0.0);
                for (k = 0; k < 4; ++k) s += V[4 * a + k] * lam[k] * V[4 * c + k];
                J[4 * a + c] = s;
            }
        if (!(J[15] >= pa_phys_mass_min[b])) J[15] = pa_phys_mass_min[b];
        phys_standard(J, pi);
        count++;
    }
#if PA_PHYS_NONNEG > 0
    for (k = 0; k < PA_PHYS_NONNEG; ++k)
        if (!(theta[pa_phys_nonneg[k]] >= 0)) theta[pa_phys_nonneg[k]] = PA_R(0.0);
#endif
    return count;
}

/* theta physical (every body inside the band, the extras >= 0): the init check of theta0 */
static int phys_consistent(const pa_real theta[])
{
    int b;
    for (b = 0; b < PA_PHYS_LINKS; ++b)
        if (!phys_body_ok(theta + pa_phys_at[b], pa_phys_eps[b], pa_phys_mass_min[b])) return 0;
#if PA_PHYS_NONNEG > 0
    for (b = 0; b < PA_PHYS_NONNEG; ++b)
        if (!(theta[pa_phys_nonneg[b]] >= 0)) return 0;
#endif
    return 1;
}

#define PA_PROJECT_PHYSICAL(theta) ((void)phys_project(theta))
#define PA_THETA_PHYSICAL(theta) phys_consistent(theta)
#else
#define PA_PROJECT_PHYSICAL(theta) ((void)0)
#define PA_THETA_PHYSICAL(theta) 1
#endif
