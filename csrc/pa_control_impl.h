/* pa_control_impl.h — the three controllers' sampled-data steps, written once for every robot.
 *
 * Hand-written, robot-agnostic. A generated <name>_control.c includes it after defining:
 *   pa_real, PA_R(x), PA_SQRT(x),      real type, literal, square root and round-to-nearest-even
 *   PA_RINT(x)                         of the robot
 *   PA_N, PA_P, PA_NX, PA_NW           dimensions (compile-time)
 *   PA_FN(x)                           name prefix: PA_FN(lk_step) -> <name>_lk_step
 *   PA_MASS_MATRIX ... PA_EKF_MODEL    the robot's model kernels
 * and including pa_linalg.h. The structs are declared in the generated <name>_control.h.
 *
 * Sampled-data semantics (identical to pyadapt.controller, the Python reference):
 *   T_k = saturate(torque(z_k, y_k, r_k)) at the actuator limits, held over the sample;
 *   z_{k+1} = discrete_update(RK4 step of length Ts of dz/dt = derivative(z, y_k, r_k, T_k)),
 *   with the measurement y_k, the reference r_k and T_k held constant over the step.
 * Safety: non-finite y or r: PA_ERR_INPUT, zero torque, state kept. Non-finite torque or state
 * (e.g. an estimated mass matrix that is not positive definite): PA_ERR_STATE, zero torque or
 * the finite torque already computed, state kept at its last finite value. So no non-finite
 * number ever leaves a step. No heap, no recursion, no VLAs; every loop is bounded by PA_N,
 * PA_P or PA_NX.
 */

#define PA_LK_NZ (2 * PA_N + PA_P)
#define PA_CR_NZ (2 * PA_N + PA_P)
#define PA_EKF_NZ (PA_NX + PA_NX * PA_NX)

/* ---- shared helpers ------------------------------------------------------------------------ */

static int all_finite(const pa_real v[], int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            return 0;
        }
    }
    return 1;
}

static int inputs_finite(const pa_real y[], const pa_real q_d[], const pa_real qd_d[],
                         const pa_real qdd_d[])
{
    return all_finite(y, PA_N) && all_finite(q_d, PA_N) && all_finite(qd_d, PA_N)
        && all_finite(qdd_d, PA_N);
}

/* Component-wise saturation at +-limit; a limit <= 0 means none. */
static void saturate(pa_real T[], const pa_real limit[])
{
    int i;
    for (i = 0; i < PA_N; ++i) {
        if (limit[i] > 0) {
            if (T[i] > limit[i]) T[i] = limit[i];
            if (T[i] < -limit[i]) T[i] = -limit[i];
        }
    }
}

static void zero(pa_real v[], int n)
{
    int i;
    for (i = 0; i < n; ++i) v[i] = PA_R(0.0);
}

/* Reference and measurement held over one sample. */
typedef struct {
    const pa_real *y, *q_d, *qd_d, *qdd_d;
} pa_inputs;

/* Generic classical RK4 step of length h for a state of size n <= PA_EKF_NZ. */
/* ctx: the controller's config (Craig, EKF) or the controller itself (Lee-Khalil). */
typedef int (*pa_deriv_fn)(const void *ctx, const pa_inputs *in, const pa_real T[],
                           const pa_real z[], pa_real dz[]);

/* sum_k x[k] y[k] with four partial sums (instruction-level parallelism for the long rows of
 * the EKF covariance; bounded by n) */
static pa_real dot(int n, const pa_real x[], const pa_real y[])
{
    pa_real s0 = PA_R(0.0), s1 = PA_R(0.0), s2 = PA_R(0.0), s3 = PA_R(0.0);
    int k = 0;
    for (; k + 3 < n; k += 4) {
        s0 += x[k] * y[k];
        s1 += x[k + 1] * y[k + 1];
        s2 += x[k + 2] * y[k + 2];
        s3 += x[k + 3] * y[k + 3];
    }
    for (; k < n; ++k) s0 += x[k] * y[k];
    return (s0 + s1) + (s2 + s3);
}

/* Is the symmetric NX x NX matrix A positive definite? Cholesky on a copy (work), with dot.
 * Not pa_cholesky: its loops are the ones the generated kernels' op counts are stated for, and
 * for NX up to ~60 the four partial sums here halve the time of the EKF's check of P. */
static int positive_definite(const pa_real A[], pa_real work[])
{
    int i, j;
    memcpy(work, A, sizeof(pa_real) * PA_NX * PA_NX);
    for (j = 0; j < PA_NX; ++j) {
        pa_real *lj = work + j * PA_NX;
        const pa_real s = lj[j] - dot(j, lj, lj);
        pa_real inv;
        if (!(s > 0) || !isfinite(s)) return 0;
        inv = PA_R(1.0) / PA_SQRT(s);
        for (i = j + 1; i < PA_NX; ++i) {
            pa_real *li = work + i * PA_NX;
            li[j] = (li[j] - dot(j, li, lj)) * inv;
        }
    }
    return 1;
}

static int rk4(pa_deriv_fn f, const void *ctx, const pa_inputs *in, const pa_real T[],
               const pa_real z[], int n, pa_real h, pa_real out[])
{
    pa_real k[PA_EKF_NZ], acc[PA_EKF_NZ], tmp[PA_EKF_NZ];
    int i, s;
    const pa_real half = PA_R(0.5) * h;
    if (f(ctx, in, T, z, k) != 0) return -1;                           /* k1 */
    for (i = 0; i < n; ++i) { acc[i] = k[i]; tmp[i] = z[i] + half * k[i]; }
    for (s = 0; s < 2; ++s) {                                         /* k2, k3 */
        if (f(ctx, in, T, tmp, k) != 0) return -1;
        for (i = 0; i < n; ++i) {
            acc[i] += PA_R(2.0) * k[i];
            tmp[i] = z[i] + (s == 0 ? half : h) * k[i];
        }
    }
    if (f(ctx, in, T, tmp, k) != 0) return -1;                         /* k4 */
    for (i = 0; i < n; ++i) out[i] = z[i] + (h / PA_R(6.0)) * (acc[i] + k[i]);
    return 0;
}

typedef void (*pa_torque_fn)(const void *ctx, const pa_inputs *in, const pa_real z[],
                             pa_real T[]);

/* The part of every controller step that is the same (see the semantics above): check the
 * inputs, compute and saturate T_k, advance a copy of the state by one RK4 step. The caller
 * applies its discrete update to znew and commits it. */
static int sampled_step(const void *ctx, pa_torque_fn torque, pa_deriv_fn deriv,
                        const pa_real limit[], pa_real Ts, const pa_real z[], int nz,
                        const pa_inputs *in, pa_real tau[], pa_real znew[], unsigned long *errors)
{
    if (!inputs_finite(in->y, in->q_d, in->qd_d, in->qdd_d)) {
        zero(tau, PA_N);
        (*errors)++;
        return PA_ERR_INPUT;
    }
    torque(ctx, in, z, tau);
    saturate(tau, limit);
    if (!all_finite(tau, PA_N)) {
        zero(tau, PA_N);
        (*errors)++;
        return PA_ERR_STATE;
    }
    if (rk4(deriv, ctx, in, tau, z, nz, Ts, znew) != 0 || !all_finite(znew, nz)) {
        (*errors)++;
        return PA_ERR_STATE;
    }
    return PA_OK;
}

/* qdd = M^-1 (T - C qd - G) at (q, qd, theta) through the generated ekf_f kernel. */
static int forward_dynamics(const pa_real q[], const pa_real qd[], const pa_real theta[],
                            const pa_real T[], pa_real qdd[])
{
    pa_real x[PA_NX], f[PA_NX];
    int i;
    for (i = 0; i < PA_N; ++i) { x[i] = q[i]; x[PA_N + i] = qd[i]; }
    for (i = 0; i < PA_P; ++i) x[2 * PA_N + i] = theta[i];
    PA_EKF_F(x, T, f);
    for (i = 0; i < PA_N; ++i) qdd[i] = f[PA_N + i];
    return all_finite(qdd, PA_N) ? 0 : -1;
}

/* Computed torque, Eq. (13): T = M(q) v + C(q, qd) qd + G(q) at theta. */
static void computed_torque(const pa_real q[], const pa_real qd[], const pa_real theta[],
                            const pa_real v[], pa_real T[])
{
    pa_real M[PA_N * PA_N], C[PA_N * PA_N], g[PA_N];
    int i, j;
    PA_MASS_MATRIX(q, theta, M);
    PA_CORIOLIS(q, qd, theta, C);
    PA_GRAVITY(q, theta, g);
    for (i = 0; i < PA_N; ++i) {
        pa_real s = g[i];
        for (j = 0; j < PA_N; ++j) s += M[i * PA_N + j] * v[j] + C[i * PA_N + j] * qd[j];
        T[i] = s;
    }
}

/* ---- Lee-Khalil, Eqs. (9)-(12) --------------------------------------------------------------- */

/* Eq. (9) with the observer's estimates; also returns the regressor and lambda for Eq. (10). */
static void lk_law(const PA_FN(lk_config) *cfg, const pa_inputs *in, const pa_real z[],
                   pa_real T[], pa_real Y[], pa_real *lam_out)
{
    const pa_real *e = z, *edot = z + PA_N, *theta = z + 2 * PA_N;
    pa_real q_hat[PA_N], qdot_r[PA_N], known[PA_N], norm2 = PA_R(0.0), lam;
    int i, j;
    for (i = 0; i < PA_N; ++i) norm2 += e[i] * e[i];
    lam = cfg->lambda0 / (PA_R(1.0) + PA_SQRT(norm2));        /* lambda = lambda0/(1 + |e|) */
    for (i = 0; i < PA_N; ++i) {
        q_hat[i] = in->q_d[i] + e[i];
        qdot_r[i] = in->qd_d[i] + edot[i] - lam * e[i];       /* qdot_r = qdot - lambda e */
    }
    PA_REGRESSOR(q_hat, qdot_r, in->qd_d, in->qdd_d, Y);      /* M qdd_d + C(q, qdot_r) qd_d + G */
    PA_REGRESSOR_OFFSET(q_hat, qdot_r, in->qd_d, in->qdd_d, known);  /* 0 unless listed */
    for (i = 0; i < PA_N; ++i) {
        pa_real s = known[i];
        for (j = 0; j < PA_P; ++j) s += Y[i * PA_P + j] * theta[j];
        T[i] = s - cfg->kd[i] * edot[i] - cfg->kp[i] * e[i];
        if (T[i] > cfg->saturation[i]) T[i] = cfg->saturation[i];          /* T^s */
        if (T[i] < -cfg->saturation[i]) T[i] = -cfg->saturation[i];
    }
    *lam_out = lam;
}

static int lk_deriv(const void *vc, const pa_inputs *in, const pa_real T[], const pa_real z[],
                    pa_real dz[])
{
    const PA_FN(lk) *c = (const PA_FN(lk) *)vc;
    const PA_FN(lk_config) *cfg = &c->cfg;
    const pa_real *e = z, *edot = z + PA_N, *theta = z + 2 * PA_N;
    pa_real Ts[PA_N], Y[PA_N * PA_P], lam, q_hat[PA_N], qdot_hat[PA_N], qdd_hat[PA_N];
    int i, j;
    (void)T;  /* Eq. (12) drives the observer with T^s at the observer's own state */
    lk_law(cfg, in, z, Ts, Y, &lam);
    for (j = 0; j < PA_P; ++j) {                               /* Eq. (10) */
        pa_real phi = PA_R(0.0), rate;
        for (i = 0; i < PA_N; ++i) phi -= Y[i * PA_P + j] * (edot[i] + lam * e[i]);
        rate = cfg->gamma[j] * phi;
        if (theta[j] >= cfg->upper[j] && phi > 0)
            rate = cfg->gamma[j] * (PA_R(1.0) + (cfg->upper[j] - theta[j]) / cfg->delta) * phi;
        if (theta[j] <= cfg->lower[j] && phi < 0)
            rate = cfg->gamma[j] * (PA_R(1.0) + (theta[j] - cfg->lower[j]) / cfg->delta) * phi;
        dz[2 * PA_N + j] = rate;
    }
    for (i = 0; i < PA_N; ++i) {
        q_hat[i] = in->q_d[i] + e[i];
        qdot_hat[i] = in->qd_d[i] + edot[i];
    }
    if (forward_dynamics(q_hat, qdot_hat, theta, Ts, qdd_hat) != 0) return -1;
    for (i = 0; i < PA_N; ++i) {                               /* Eqs. (11)-(12) */
        const pa_real innov = (in->y[i] - in->q_d[i]) - e[i];
        dz[i] = edot[i] + c->gain1[i] * innov;
        dz[PA_N + i] = c->gain2[i] * innov - in->qdd_d[i] + qdd_hat[i];
    }
    return 0;
}

int PA_FN(lk_init)(PA_FN(lk) *c, const PA_FN(lk_config) *cfg)
{
    int i;
    if (c == 0 || cfg == 0) return PA_ERR_CONFIG;
    if (!(cfg->Ts > 0) || !(cfg->epsilon > 0) || !(cfg->delta > 0) || !(cfg->lambda0 > 0))
        return PA_ERR_CONFIG;
    for (i = 0; i < PA_P; ++i)
        if (!(cfg->gamma[i] >= 0) || !(cfg->lower[i] < cfg->upper[i]) || !isfinite(cfg->theta0[i]))
            return PA_ERR_CONFIG;
    for (i = 0; i < PA_N; ++i)
        if (!(cfg->saturation[i] > 0) || !(cfg->L1[i] > 0) || !(cfg->L2[i] > 0)
            || !isfinite(cfg->kp[i]) || !isfinite(cfg->kd[i]) || !isfinite(cfg->torque_limit[i]))
            return PA_ERR_CONFIG;
    c->cfg = *cfg;
    for (i = 0; i < PA_N; ++i) {
        c->gain1[i] = cfg->L1[i] / cfg->epsilon;
        c->gain2[i] = cfg->L2[i] / (cfg->epsilon * cfg->epsilon);
    }
    c->steps = 0;
    c->errors = 0;
    return PA_FN(lk_reset)(c, 0, 0);
}

int PA_FN(lk_reset)(PA_FN(lk) *c, const pa_real y0[], const pa_real q_d0[])
{
    int i;
    for (i = 0; i < PA_N; ++i) {
        c->z[i] = (y0 != 0 && q_d0 != 0) ? y0[i] - q_d0[i] : PA_R(0.0);  /* x1_hat = e(0) */
        c->z[PA_N + i] = PA_R(0.0);
    }
    for (i = 0; i < PA_P; ++i) c->z[2 * PA_N + i] = c->cfg.theta0[i];
    return all_finite(c->z, PA_LK_NZ) ? PA_OK : PA_ERR_INPUT;
}

static void lk_torque(const void *vc, const pa_inputs *in, const pa_real z[], pa_real T[])
{
    pa_real Y[PA_N * PA_P], lam;
    lk_law(&((const PA_FN(lk) *)vc)->cfg, in, z, T, Y, &lam);
}

int PA_FN(lk_step)(PA_FN(lk) *c, const pa_real y[], const pa_real q_d[], const pa_real qd_d[],
                   const pa_real qdd_d[], pa_real tau[])
{
    pa_inputs in;
    pa_real znew[PA_LK_NZ];
    int status;
    in.y = y; in.q_d = q_d; in.qd_d = qd_d; in.qdd_d = qdd_d;
    c->steps++;
    status = sampled_step(c, lk_torque, lk_deriv, c->cfg.torque_limit, c->cfg.Ts, c->z,
                          PA_LK_NZ, &in, tau, znew, &c->errors);
    if (status == PA_OK) memcpy(c->z, znew, sizeof znew);
    return status;
}

/* ---- Craig-Hsu-Sastry with the linear observer, Eqs. (13)-(17) -------------------------------- */

static void craig_position(const PA_FN(craig_config) *cfg, const pa_inputs *in,
                           const pa_real z[], const pa_real **q)
{
    *q = cfg->position_measured ? in->y : z;
}

static void craig_qdd_star(const PA_FN(craig_config) *cfg, const pa_inputs *in,
                           const pa_real q[], const pa_real qd[], pa_real v[])
{
    int i;
    for (i = 0; i < PA_N; ++i)                                 /* Eq. (14) */
        v[i] = in->qdd_d[i] + cfg->kv[i] * (in->qd_d[i] - qd[i]) + cfg->kp[i] * (in->q_d[i] - q[i]);
}

static void craig_torque(const void *vcfg, const pa_inputs *in, const pa_real z[], pa_real T[])
{
    const PA_FN(craig_config) *cfg = (const PA_FN(craig_config) *)vcfg;
    const pa_real *q, *qd = z + PA_N, *theta = z + 2 * PA_N;
    pa_real v[PA_N];
    craig_position(cfg, in, z, &q);
    craig_qdd_star(cfg, in, q, qd, v);
    computed_torque(q, qd, theta, v, T);                      /* Eq. (13) */
}

static int craig_deriv(const void *vcfg, const pa_inputs *in, const pa_real T[],
                       const pa_real z[], pa_real dz[])
{
    const PA_FN(craig_config) *cfg = (const PA_FN(craig_config) *)vcfg;
    const pa_real *q, *qd = z + PA_N, *theta = z + 2 * PA_N;
    pa_real v[PA_N], qdd[PA_N], E1[PA_N], M[PA_N * PA_N], Y[PA_N * PA_P];
    int i, j;
    (void)T;
    craig_position(cfg, in, z, &q);
    craig_qdd_star(cfg, in, q, qd, v);
    for (i = 0; i < PA_N; ++i) {
        const pa_real innov = in->y[i] - z[i];
        dz[i] = qd[i] + cfg->K1[i] * innov;                    /* Eq. (17) */
        dz[PA_N + i] = v[i] + cfg->K2[i] * innov;
        qdd[i] = dz[PA_N + i];                                 /* acceleration estimate */
        E1[i] = (in->qd_d[i] - qd[i]) + cfg->psi[i] * (in->q_d[i] - q[i]);
    }
    PA_MASS_MATRIX(q, theta, M);
    if (pa_cholesky(PA_N, M) != 0) return -1;
    pa_cholesky_solve(PA_N, M, 1, E1);                          /* M^-1 E1 */
    PA_REGRESSOR(q, qd, qd, qdd, Y);                           /* Y(q, qd, qdd) */
    for (j = 0; j < PA_P; ++j) {                               /* Eq. (15) */
        pa_real s = PA_R(0.0);
        for (i = 0; i < PA_N; ++i) s += Y[i * PA_P + j] * E1[i];
        dz[2 * PA_N + j] = cfg->gamma[j] * s;
    }
    return 0;
}

int PA_FN(craig_init)(PA_FN(craig) *c, const PA_FN(craig_config) *cfg)
{
    int i;
    if (c == 0 || cfg == 0) return PA_ERR_CONFIG;
    if (!(cfg->Ts > 0) || !(cfg->delta > 0)) return PA_ERR_CONFIG;
    for (i = 0; i < PA_P; ++i)
        if (!(cfg->gamma[i] >= 0) || !(cfg->lower[i] < cfg->upper[i]) || !isfinite(cfg->theta0[i]))
            return PA_ERR_CONFIG;
    for (i = 0; i < PA_N; ++i)
        if (!isfinite(cfg->kp[i]) || !isfinite(cfg->kv[i]) || !isfinite(cfg->psi[i])
            || !isfinite(cfg->K1[i]) || !isfinite(cfg->K2[i]) || !isfinite(cfg->torque_limit[i]))
            return PA_ERR_CONFIG;
    c->cfg = *cfg;
    c->steps = 0;
    c->errors = 0;
    return PA_FN(craig_reset)(c, 0);
}

int PA_FN(craig_reset)(PA_FN(craig) *c, const pa_real y0[])
{
    int i;
    for (i = 0; i < PA_N; ++i) {
        c->z[i] = y0 != 0 ? y0[i] : PA_R(0.0);                 /* q_hat(0) = y(0), at rest */
        c->z[PA_N + i] = PA_R(0.0);
    }
    for (i = 0; i < PA_P; ++i) c->z[2 * PA_N + i] = c->cfg.theta0[i];
    return all_finite(c->z, PA_CR_NZ) ? PA_OK : PA_ERR_INPUT;
}

int PA_FN(craig_step)(PA_FN(craig) *c, const pa_real y[], const pa_real q_d[],
                      const pa_real qd_d[], const pa_real qdd_d[], pa_real tau[])
{
    pa_inputs in;
    pa_real znew[PA_CR_NZ];
    int j, status;
    in.y = y; in.q_d = q_d; in.qd_d = qd_d; in.qdd_d = qdd_d;
    c->steps++;
    status = sampled_step(&c->cfg, craig_torque, craig_deriv, c->cfg.torque_limit, c->cfg.Ts,
                          c->z, PA_CR_NZ, &in, tau, znew, &c->errors);
    if (status != PA_OK) return status;
    for (j = 0; j < PA_P; ++j) {                               /* reset, Eq. (16) */
        pa_real *th = &znew[2 * PA_N + j];
        if (*th <= c->cfg.lower[j] - c->cfg.delta) *th = c->cfg.lower[j];
        if (*th >= c->cfg.upper[j] + c->cfg.delta) *th = c->cfg.upper[j];
    }
    memcpy(c->z, znew, sizeof znew);
    return PA_OK;
}

/* ---- Gourdeau-Schwartz EKF, Eqs. (13)-(14), (18)-(26) ---------------------------------------- */

static void ekf_torque(const void *vcfg, const pa_inputs *in, const pa_real z[], pa_real T[])
{
    const PA_FN(ekf_config) *cfg = (const PA_FN(ekf_config) *)vcfg;
    const pa_real *q = z, *qd = z + PA_N, *theta = z + 2 * PA_N;
    pa_real v[PA_N];
    int i;
    for (i = 0; i < PA_N; ++i)                                 /* Eq. (14) */
        v[i] = in->qdd_d[i] + cfg->kv[i] * (in->qd_d[i] - qd[i]) + cfg->kp[i] * (in->q_d[i] - q[i]);
    computed_torque(q, qd, theta, v, T);                      /* Eq. (13) */
}

/* Eqs. (25)-(26) on z = [x_hat, P]. Uses the structure F = [[0, I, 0], [Fa], [0, 0, 0]] (Fa is
 * N x NX), Gw Q Gw^T = blockdiag(0, M^-1 Q1 M^-T, Q2), H = [I 0 0] and the symmetry of P
 * (P[a][i] = P[i][a], so every product runs along contiguous rows): the upper triangle of
 * dP = F P + (F P)^T - P H^T R^-1 H P + Gw Q Gw^T is computed in O(N NX^2) instead of
 * O(NX^3) and mirrored. */
static int ekf_deriv(const void *vcfg, const pa_inputs *in, const pa_real T[], const pa_real z[],
                     pa_real dz[])
{
    const PA_FN(ekf_config) *cfg = (const PA_FN(ekf_config) *)vcfg;
    const pa_real *x = z, *P = z + PA_NX;
    pa_real *dx = dz, *dP = dz + PA_NX;
    pa_real f[PA_NX], F[PA_NX * PA_NX], Minv[PA_N * PA_N], FP[PA_N * PA_NX], innov[PA_N];
    pa_real rinv[PA_N], c[PA_N];
    int a, b, i;
    PA_EKF_MODEL(x, T, f, F, Minv);                             /* Eqs. (18), (19), (21) */
    if (!all_finite(f, PA_NX)) return -1;
    for (i = 0; i < PA_N; ++i) {
        rinv[i] = PA_R(1.0) / cfg->R[i];
        innov[i] = (in->y[i] - x[i]) * rinv[i];                 /* R^-1 (y - H x) */
    }
    for (a = 0; a < PA_NX; ++a) dx[a] = f[a];                   /* Eq. (25): f + P H^T R^-1 (.) */
    for (i = 0; i < PA_N; ++i)
        for (a = 0; a < PA_NX; ++a) dx[a] += P[i * PA_NX + a] * innov[i];
    for (i = 0; i < PA_N; ++i)                                  /* FP = Fa P (rows N..2N of F P) */
        for (b = 0; b < PA_NX; ++b)                             /* (Fa P)[i][b] = Fa[i] . P[b] */
            FP[i * PA_NX + b] = dot(PA_NX, F + (PA_N + i) * PA_NX, P + b * PA_NX);
    for (a = 0; a < PA_NX; ++a) {
        pa_real *row = dP + a * PA_NX;
        /* (F P)[a][b]: rows 0..N are P[N + a][b], rows N..2N are FP, the rest zero */
        if (a < PA_N)
            for (b = a; b < PA_NX; ++b) row[b] = P[(PA_N + a) * PA_NX + b];
        else if (a < 2 * PA_N)
            for (b = a; b < PA_NX; ++b) row[b] = FP[(a - PA_N) * PA_NX + b];
        else
            for (b = a; b < PA_NX; ++b) row[b] = PA_R(0.0);
        /* (F P)^T[a][b] = (F P)[b][a]: P[N + b][a] = P[a][N + b] for b < N, FP[b - N][a] */
        for (b = a; b < PA_N; ++b) row[b] += P[a * PA_NX + PA_N + b];
        for (b = a > PA_N ? a : PA_N; b < 2 * PA_N; ++b) row[b] += FP[(b - PA_N) * PA_NX + a];
        for (i = 0; i < PA_N; ++i) c[i] = P[a * PA_NX + i] * rinv[i];
        for (b = a; b < PA_NX; ++b) {                           /* - P H^T R^-1 H P */
            pa_real s = PA_R(0.0);
            for (i = 0; i < PA_N; ++i) s += c[i] * P[i * PA_NX + b];   /* rows of H P */
            row[b] -= s;
        }
        if (a >= PA_N && a < 2 * PA_N)                          /* M^-1 Q1 M^-T block */
            for (b = a; b < 2 * PA_N; ++b)
                for (i = 0; i < PA_N; ++i)
                    row[b] += Minv[(a - PA_N) * PA_N + i] * cfg->Q1[i] * Minv[(b - PA_N) * PA_N + i];
        if (a >= 2 * PA_N) row[a] += cfg->Q2[a - 2 * PA_N];     /* Q2 block */
    }
    for (a = 0; a < PA_NX; ++a)
        for (b = a + 1; b < PA_NX; ++b) dP[b * PA_NX + a] = dP[a * PA_NX + b];
    return 0;
}

int PA_FN(ekf_init)(PA_FN(ekf) *c, const PA_FN(ekf_config) *cfg)
{
    int i;
    if (c == 0 || cfg == 0 || !(cfg->Ts > 0)) return PA_ERR_CONFIG;
    for (i = 0; i < PA_N; ++i)
        if (!(cfg->R[i] > 0) || !(cfg->Q1[i] >= 0) || !isfinite(cfg->kp[i]) || !isfinite(cfg->kv[i])
            || !isfinite(cfg->torque_limit[i]))
            return PA_ERR_CONFIG;
    for (i = 0; i < PA_P; ++i)
        if (!(cfg->Q2[i] >= 0) || !isfinite(cfg->theta0[i])) return PA_ERR_CONFIG;
    for (i = 0; i < PA_NX; ++i)
        if (!(cfg->P0[i] > 0)) return PA_ERR_CONFIG;
    c->cfg = *cfg;
    c->steps = 0;
    c->errors = 0;
    c->cov_events = 0;
    return PA_FN(ekf_reset)(c, 0);
}

int PA_FN(ekf_reset)(PA_FN(ekf) *c, const pa_real y0[])
{
    int i;
    zero(c->z, PA_EKF_NZ);
    for (i = 0; i < PA_N; ++i) c->z[i] = y0 != 0 ? y0[i] : PA_R(0.0);
    for (i = 0; i < PA_P; ++i) c->z[2 * PA_N + i] = c->cfg.theta0[i];
    for (i = 0; i < PA_NX; ++i) c->z[PA_NX + i * PA_NX + i] = c->cfg.P0[i];  /* P(0) diagonal */
    return all_finite(c->z, PA_EKF_NZ) ? PA_OK : PA_ERR_INPUT;
}

int PA_FN(ekf_step)(PA_FN(ekf) *c, const pa_real y[], const pa_real q_d[], const pa_real qd_d[],
                    const pa_real qdd_d[], pa_real tau[])
{
    pa_inputs in;
    pa_real znew[PA_EKF_NZ], L[PA_NX * PA_NX];
    pa_real *P = znew + PA_NX;
    int a, b, status;
    in.y = y; in.q_d = q_d; in.qd_d = qd_d; in.qdd_d = qdd_d;
    c->steps++;
    status = sampled_step(&c->cfg, ekf_torque, ekf_deriv, c->cfg.torque_limit, c->cfg.Ts, c->z,
                          PA_EKF_NZ, &in, tau, znew, &c->errors);
    if (status != PA_OK) return status;
    for (a = 0; a < PA_NX; ++a)                                 /* P <- (P + P^T) / 2 */
        for (b = a + 1; b < PA_NX; ++b) {
            const pa_real m = PA_R(0.5) * (P[a * PA_NX + b] + P[b * PA_NX + a]);
            P[a * PA_NX + b] = m;
            P[b * PA_NX + a] = m;
        }
    if (!positive_definite(P, L)) {                             /* positive definite? */
        c->cov_events++;                                        /* counted and reported */
        status = PA_WARN_COVARIANCE;
    }
    memcpy(c->z, znew, sizeof znew);
    return status;
}

/* ---- plant and closed-loop simulation (for tests, benchmarks and the firmware example) -------- */

/* Advance the plant of Eq. (1) at parameters theta by `substeps` RK4 steps of length h with the
 * torque held: x = [q, qd]. */
void PA_FN(plant_step)(pa_real q[], pa_real qd[], const pa_real tau[], const pa_real theta[],
                       pa_real h, int substeps)
{
    pa_real x[PA_NX], k[4][PA_NX], xs[PA_NX], f[PA_NX];
    int s, st, i;
    for (i = 0; i < PA_P; ++i) x[2 * PA_N + i] = theta[i];
    for (s = 0; s < substeps; ++s) {
        for (i = 0; i < PA_N; ++i) { x[i] = q[i]; x[PA_N + i] = qd[i]; }
        memcpy(xs, x, sizeof xs);
        for (st = 0; st < 4; ++st) {
            const pa_real c = st == 0 ? PA_R(0.0) : (st == 3 ? h : PA_R(0.5) * h);
            if (st > 0)
                for (i = 0; i < 2 * PA_N; ++i) xs[i] = x[i] + c * k[st - 1][i];
            PA_EKF_F(xs, tau, f);
            for (i = 0; i < 2 * PA_N; ++i) k[st][i] = f[i];
        }
        for (i = 0; i < PA_N; ++i) {
            q[i] = x[i] + (h / PA_R(6.0)) * (k[0][i] + PA_R(2.0) * k[1][i] + PA_R(2.0) * k[2][i] + k[3][i]);
            qd[i] = x[PA_N + i] + (h / PA_R(6.0)) * (k[0][PA_N + i] + PA_R(2.0) * k[1][PA_N + i]
                                                   + PA_R(2.0) * k[2][PA_N + i] + k[3][PA_N + i]);
        }
    }
}

typedef int (*pa_step_fn)(void *c, const pa_real y[], const pa_real q_d[], const pa_real qd_d[],
                          const pa_real qdd_d[], pa_real tau[]);

/* Closed loop in sampled mode, as pyadapt.simulate: at sample k the position is measured
 * (y = q + noise[k], or quantised to lsb when lsb > 0), the controller steps and the plant is
 * integrated over Ts. ref holds (steps + 1) rows of [q_d, qd_d, qdd_d]; noise (steps x N) may be
 * null. Logs (each may be null) get the state at t_k, the torque applied over [t_k, t_k+1) and
 * the controller state before the step. Returns the number of samples completed, negated when
 * the run stopped because it diverged: a step reported an error, the state is not finite or
 * |q - q_d| exceeds `divergence` (also after the last sample). */
static long closed_loop(void *c, pa_step_fn step, const pa_real *z, int nz, long steps,
                        int substeps, pa_real Ts, const pa_real theta[], const pa_real ref[],
                        const pa_real noise[], pa_real lsb, const pa_real q0[], pa_real divergence,
                        pa_real log_q[], pa_real log_qd[], pa_real log_tau[], pa_real log_z[])
{
    pa_real q[PA_N], qd[PA_N], y[PA_N], tau[PA_N];
    long k;
    int i, status;
    for (i = 0; i < PA_N; ++i) { q[i] = q0[i]; qd[i] = PA_R(0.0); }
    for (k = 0; k < steps; ++k) {
        const pa_real *r = ref + k * 3 * PA_N, *rn = ref + (k + 1) * 3 * PA_N;
        for (i = 0; i < PA_N; ++i) {
            if (lsb > 0) y[i] = lsb * PA_RINT(q[i] / lsb);
            else y[i] = noise != 0 ? q[i] + noise[k * PA_N + i] : q[i];
        }
        if (log_z != 0) memcpy(log_z + k * nz, z, (size_t)nz * sizeof(pa_real));
        status = step(c, y, r, r + PA_N, r + 2 * PA_N, tau);
        if (status == PA_ERR_STATE || status == PA_ERR_INPUT) return -k;  /* diverged */
        for (i = 0; i < PA_N; ++i) {
            if (log_q != 0) log_q[k * PA_N + i] = q[i];
            if (log_qd != 0) log_qd[k * PA_N + i] = qd[i];
            if (log_tau != 0) log_tau[k * PA_N + i] = tau[i];
        }
        PA_FN(plant_step)(q, qd, tau, theta, Ts / (pa_real)substeps, substeps);
        if (!all_finite(q, PA_N) || !all_finite(qd, PA_N) || !all_finite(z, nz)) return -(k + 1);
        for (i = 0; i < PA_N; ++i) {
            pa_real e = q[i] - rn[i];
            if (e > divergence || e < -divergence) return -(k + 1);
        }
    }
    return steps;
}

/* One adapter and one public simulate function per controller. */
#define PA_DEFINE_SIMULATE(ctrl, NZ)                                                             \
    static int ctrl##_step_any(void *c, const pa_real y[], const pa_real q_d[],                 \
                               const pa_real qd_d[], const pa_real qdd_d[], pa_real tau[])      \
    {                                                                                            \
        return PA_FN(ctrl##_step)((PA_FN(ctrl) *)c, y, q_d, qd_d, qdd_d, tau);                   \
    }                                                                                            \
    long PA_FN(ctrl##_simulate)(PA_FN(ctrl) *c, long steps, int substeps, const pa_real theta[], \
                                const pa_real ref[], const pa_real noise[], pa_real lsb,         \
                                const pa_real q0[], pa_real divergence, pa_real log_q[],         \
                                pa_real log_qd[], pa_real log_tau[], pa_real log_z[])            \
    {                                                                                            \
        return closed_loop(c, ctrl##_step_any, c->z, NZ, steps, substeps, c->cfg.Ts, theta, ref, \
                           noise, lsb, q0, divergence, log_q, log_qd, log_tau, log_z);           \
    }

PA_DEFINE_SIMULATE(lk, PA_LK_NZ)
PA_DEFINE_SIMULATE(craig, PA_CR_NZ)
PA_DEFINE_SIMULATE(ekf, PA_EKF_NZ)
