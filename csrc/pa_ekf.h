/* pa_ekf.h — Gourdeau-Schwartz adaptive control with an EKF, Eqs. (13)-(14), (18)-(26)
 * (included by pa_control_impl.h after pa_step.h and pa_craig.h).
 * z = [x_hat = (q, qd, theta), P (row-major NX x NX)]. */

static PA_HOT void ekf_torque(const void *vc, pa_inputs *in, const pa_real z[], pa_real T[])
{
    const PA_FN(ekf_config) *cfg = &((const PA_FN(ekf) *)vc)->cfg;
    const pa_real *q = z, *qd = z + PA_N, *theta = z + 2 * PA_N;
    pa_real v[PA_N];
    servo_acceleration(cfg->kp, cfg->kv, in, q, qd, v);        /* Eq. (14) */
    computed_torque(q, qd, theta, v, T);                      /* Eq. (13) */
}

/* FP = Fa P (N x NX): (Fa P)[i][b] = Fa[i] . P[b] (P symmetric), each a contiguous dot product
 * with four partial sums (measured: faster than sums of P's rows, which load and store FP at
 * every term). */
static void dense_rows_times_P(const pa_real Fa[], const pa_real P[], pa_real FP[])
{
    int i, b;
    for (i = 0; i < PA_N; ++i)
        for (b = 0; b < PA_NX; ++b) FP[i * PA_NX + b] = dot(PA_NX, Fa + i * PA_NX, P + b * PA_NX);
}

/* P's lower triangle := its upper one (the Riccati kernels form only the upper triangle). */
static void mirror_upper(pa_real P[])
{
    int a, b;
    for (a = 0; a < PA_NX; ++a)
        for (b = a + 1; b < PA_NX; ++b) P[b * PA_NX + a] = P[a * PA_NX + b];
}

/* Eqs. (25)-(26) on z = [x_hat, P], from the blocks of f, F and Gw that depend on x (PA_EKF_MODEL:
 * qdd, Fa = d qdd / dx (N x NX) and M^-1; nothing constant is formed):
 *   f = [qd, qdd, 0],  F = [[0, I, 0], [Fa], [0, 0, 0]],  Gw Q Gw^T = blockdiag(0, M^-1 Q1 M^-T, Q2)
 * so the rows of F P are P's rows N..2N-1, then Fa P, then zero. With H = [I 0 0] (Eq. (24))
 * and the symmetry of P (P[a][i] = P[i][a], so every product runs along contiguous rows) the
 * upper triangle of dP = F P + (F P)^T - P H^T R^-1 H P + Gw Q Gw^T is computed in O(N NX^2)
 * instead of O(NX^3) and mirrored. A rejected measurement row carries no information:
 * R^-1 = 0 there. */
static PA_HOT int ekf_deriv(const void *vc, const pa_inputs *in, const pa_real T[], const pa_real z[],
                     pa_real dz[])
{
    const PA_FN(ekf_config) *cfg = &((const PA_FN(ekf) *)vc)->cfg;
    const pa_real *x = z, *P = z + PA_NX;
    pa_real *dx = dz, *dP = dz + PA_NX;
    pa_real qdd[PA_N], Fa[PA_N * PA_NX], Minv[PA_N * PA_N], MQ[PA_N * PA_N], FP[PA_N * PA_NX];
    pa_real innov[PA_N], rinv[PA_N], c[PA_N];
    int a, b, i;
    PA_EKF_MODEL(x, T, qdd, Fa, Minv);                          /* Eqs. (18), (19), (21) */
    if (!all_finite(x + PA_N, PA_N) || !all_finite(qdd, PA_N)) return -1;   /* f finite */
    for (i = 0; i < PA_N; ++i) {
        rinv[i] = in->accept[i] ? PA_R(1.0) / cfg->R[i] : PA_R(0.0);
        innov[i] = (in->y[i] - x[i]) * rinv[i];                 /* R^-1 (y - H x) */
    }
    for (i = 0; i < PA_N; ++i) {                                /* Eq. (25): f + P H^T R^-1 (.) */
        dx[i] = x[PA_N + i];
        dx[PA_N + i] = qdd[i];
    }
    for (a = 2 * PA_N; a < PA_NX; ++a) dx[a] = PA_R(0.0);
    for (i = 0; i < PA_N; ++i)
        for (a = 0; a < PA_NX; ++a) dx[a] += P[i * PA_NX + a] * innov[i];
    if (in->frozen)                                             /* adaptation frozen */
        for (a = 2 * PA_N; a < PA_NX; ++a) dx[a] = PA_R(0.0);
    dense_rows_times_P(Fa, P, FP);                              /* rows N..2N of F P */
    for (i = 0; i < PA_N; ++i)                                  /* M^-1 Q1 */
        for (b = 0; b < PA_N; ++b) MQ[i * PA_N + b] = Minv[i * PA_N + b] * cfg->Q1[b];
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
                    row[b] += MQ[(a - PA_N) * PA_N + i] * Minv[(b - PA_N) * PA_N + i];
        if (a >= 2 * PA_N) row[a] += cfg->Q2[a - 2 * PA_N];     /* Q2 block */
    }
    mirror_upper(dP);
    return 0;
}

/* PA_INTEGRATOR_DISCRETE: the discrete-time EKF, one measurement update and one prediction
 * (as pyadapt.controllers.ekf.EKF.discrete_step). z holds the prediction x_k|k-1, P_k|k-1. With the accepted
 * rows A, R_d = R / Ts (the per-sample variance of the intensity R) and nu = y_A - q_hat_A:
 *   update   S = P_AA + R_d,  W = S^-1 P_A: (= K^T),  x+ = x + W^T nu,  P+ = P - P_:A W
 *   predict  x' = x+ + Ts f(x+, T),  P' = Phi P+ Phi^T + Ts Gw Q Gw^T,  Phi = I + Ts F
 * The prediction is expanded as P' = P+ + Ts (F P+ + (F P+)^T) + Ts^2 F P+ F^T + Ts Gw Q Gw^T:
 * with the structure of F (ekf_deriv) F P+ has P+'s velocity rows as its position rows, the
 * N dense rows Fa P+ and zero rows for theta, and F P+ F^T is zero outside the (q, qd) blocks,
 * so one product Fa P+ (N NX^2) and Fa P+ Fa^T (N^2 NX) carry all of it. Only the upper
 * triangle is formed (every read below the row being written is of P+), then mirrored. */
static PA_HOT int ekf_discrete(const void *vc, const pa_inputs *in, const pa_real T[],
                        const pa_real z[], pa_real out[])
{
    const PA_FN(ekf_config) *cfg = &((const PA_FN(ekf) *)vc)->cfg;
    const pa_real h = cfg->Ts, h2 = cfg->Ts * cfg->Ts;
    const pa_real *Pz = z + PA_NX;
    pa_real *x = out, *P = out + PA_NX;
    pa_real S[PA_N * PA_N], W[PA_N * PA_NX], nu[PA_N], qdd[PA_N], Fa[PA_N * PA_NX];
    pa_real Minv[PA_N * PA_N], MQ[PA_N * PA_N], FP[PA_N * PA_NX], V[PA_N * PA_N];
    int idx[PA_N], m = 0, a, b, i, j;
    memcpy(out, z, sizeof(pa_real) * PA_EKF_NZ);
    for (i = 0; i < PA_N; ++i)
        if (in->accept[i]) idx[m++] = i;
    if (m > 0) {                                                /* measurement update */
        for (a = 0; a < m; ++a) {
            for (b = 0; b < m; ++b) S[a * m + b] = Pz[idx[a] * PA_NX + idx[b]];
            S[a * m + a] += cfg->R[idx[a]] / h;
            nu[a] = in->y[idx[a]] - x[idx[a]];
            memcpy(W + a * PA_NX, Pz + idx[a] * PA_NX, sizeof(pa_real) * PA_NX);
        }
        if (pa_ldlt(m, S) != 0) return -1;
        pa_ldlt_solve(m, S, PA_NX, W);                          /* W = S^-1 P_A: */
        for (b = 0; b < PA_NX; ++b) {
            pa_real s = PA_R(0.0);
            if (in->frozen && b >= 2 * PA_N) break;             /* adaptation frozen */
            for (a = 0; a < m; ++a) s += W[a * PA_NX + b] * nu[a];
            x[b] += s;
        }
        for (a = 0; a < PA_NX; ++a)                             /* P+ = P - P_:A W (upper) */
            for (i = 0; i < m; ++i) {
                const pa_real w = Pz[a * PA_NX + idx[i]];
                for (b = a; b < PA_NX; ++b) P[a * PA_NX + b] -= w * W[i * PA_NX + b];
            }
        mirror_upper(P);
    }
    PA_EKF_MODEL(x, T, qdd, Fa, Minv);                          /* Eqs. (18), (19), (21) */
    if (!all_finite(x + PA_N, PA_N) || !all_finite(qdd, PA_N)) return -1;
    dense_rows_times_P(Fa, P, FP);                              /* FP = Fa P+ */
    for (i = 0; i < PA_N; ++i)                                  /* V = Fa P+ Fa^T (upper) */
        for (j = i; j < PA_N; ++j) V[i * PA_N + j] = dot(PA_NX, FP + i * PA_NX, Fa + j * PA_NX);
    for (i = 0; i < PA_N; ++i)                                  /* M^-1 Q1 */
        for (b = 0; b < PA_N; ++b) MQ[i * PA_N + b] = Minv[i * PA_N + b] * cfg->Q1[b];
    for (a = 0; a < 2 * PA_N; ++a) {
        pa_real *row = P + a * PA_NX;
        /* + Ts (F P+)[a][b]: P+[N + a][b] for position rows, FP[a - N][b] for velocity rows */
        const pa_real *fp = a < PA_N ? P + (PA_N + a) * PA_NX : FP + (a - PA_N) * PA_NX;
        for (b = a; b < PA_NX; ++b) row[b] += h * fp[b];
        /* + Ts (F P+)^T[a][b] = Ts (F P+)[b][a] for b < 2N (zero for theta columns) */
        for (b = a; b < PA_N; ++b) row[b] += h * P[(PA_N + b) * PA_NX + a];
        for (b = a > PA_N ? a : PA_N; b < 2 * PA_N; ++b) row[b] += h * FP[(b - PA_N) * PA_NX + a];
        /* + Ts^2 (F P+ F^T)[a][b]: P+[N + a][N + b], FP[j][N + a], FP[i][N + b], V[i][j] */
        for (b = a; b < 2 * PA_N; ++b) {
            pa_real g;
            if (a < PA_N)
                g = b < PA_N ? P[(PA_N + a) * PA_NX + PA_N + b] : FP[(b - PA_N) * PA_NX + PA_N + a];
            else
                g = V[(a - PA_N) * PA_N + (b - PA_N)];
            row[b] += h2 * g;
        }
        if (a >= PA_N)                                          /* + Ts M^-1 Q1 M^-T */
            for (b = a; b < 2 * PA_N; ++b) {
                pa_real g = PA_R(0.0);
                for (i = 0; i < PA_N; ++i)
                    g += MQ[(a - PA_N) * PA_N + i] * Minv[(b - PA_N) * PA_N + i];
                row[b] += h * g;
            }
    }
    for (a = 2 * PA_N; a < PA_NX; ++a) P[a * PA_NX + a] += h * cfg->Q2[a - 2 * PA_N];   /* Ts Q2 */
    mirror_upper(P);
    for (i = 0; i < PA_N; ++i) {                                /* x' = x+ + Ts f(x+, T) */
        x[i] += h * x[PA_N + i];
        x[PA_N + i] += h * qdd[i];
    }
    return 0;
}

/* Innovation gate on the accepted rows: nu^T S^-1 nu <= gate_chi2 with nu = y - q_hat and
 * S = P_qq + R / Ts (R is an intensity; R / Ts the per-sample variance). 1: accept. */
static PA_HOT int ekf_gate(const void *vc, const pa_real z[], const pa_real y[], const pa_real yhat[],
                    const int accept[])
{
    const PA_FN(ekf_config) *cfg = &((const PA_FN(ekf) *)vc)->cfg;
    const pa_real *P = z + PA_NX;
    pa_real S[PA_N * PA_N], nu[PA_N], w[PA_N], d2 = PA_R(0.0);
    int idx[PA_N], m = 0, a, b;
    if (!(cfg->gate_chi2 > 0)) return 1;
    for (a = 0; a < PA_N; ++a)
        if (accept[a]) idx[m++] = a;
    if (m == 0) return 1;
    for (a = 0; a < m; ++a) {
        for (b = 0; b < m; ++b) S[a * m + b] = P[idx[a] * PA_NX + idx[b]];
        S[a * m + a] += cfg->R[idx[a]] / cfg->Ts;
        nu[a] = w[a] = y[idx[a]] - yhat[idx[a]];
    }
    if (pa_ldlt(m, S) != 0) return 1;                           /* no usable S: no gate */
    pa_ldlt_solve(m, S, 1, w);
    for (a = 0; a < m; ++a) d2 += nu[a] * w[a];
    return d2 <= cfg->gate_chi2;
}

/* State r's covariance row and column re-initialised: zero, P0_r on the diagonal. */
static void ekf_reset_covariance(const void *vc, pa_real z[], int r)
{
    const PA_FN(ekf_config) *cfg = &((const PA_FN(ekf) *)vc)->cfg;
    pa_real *P = z + PA_NX;
    int a;
    for (a = 0; a < PA_NX; ++a) {
        P[r * PA_NX + a] = PA_R(0.0);
        P[a * PA_NX + r] = PA_R(0.0);
    }
    P[r * PA_NX + r] = cfg->P0[r];
}

/* Joint i's position estimate re-initialised: x_i = y, its covariance row and column P0_i. */
static void ekf_reinit_joint(const void *vc, const pa_inputs *in, pa_real z[], int i, pa_real y)
{
    position_reinit_joint(vc, in, z, i, y);
    ekf_reset_covariance(vc, z, i);
}

/* Joint i on the reference (a stuck reading): q_i = pos, qd_i = qd_d_i, their rows P0. */
static void ekf_follow_reference(const void *vc, const pa_inputs *in, pa_real z[], int i,
                                 pa_real pos)
{
    position_follow_reference(vc, in, z, i, pos);
    ekf_reset_covariance(vc, z, i);
    ekf_reset_covariance(vc, z, PA_N + i);
}

static void ekf_restart(const void *vc, const pa_inputs *in, pa_real z[], const pa_real ypos[],
                        const pa_real theta[])
{
    const PA_FN(ekf_config) *cfg = &((const PA_FN(ekf) *)vc)->cfg;
    int a;
    craig_restart(vc, in, z, ypos, theta);                      /* x = [y, qd_d, theta] */
    zero(z + PA_NX, PA_NX * PA_NX);
    for (a = 0; a < PA_NX; ++a) z[PA_NX + a * PA_NX + a] = cfg->P0[a];
}

/* P <- (P + P^T) / 2; theta_hat clipped to [lower, upper] (a projection of the estimate onto
 * the bounds, as Lee-Khalil's and Craig's laws keep theirs inside). */
static PA_HOT void ekf_update(const void *vc, pa_real z[])
{
    const PA_FN(ekf_config) *cfg = &((const PA_FN(ekf) *)vc)->cfg;
    pa_real *P = z + PA_NX;
    int a, b;
    for (a = 0; a < PA_NX; ++a)
        for (b = a + 1; b < PA_NX; ++b) {
            const pa_real m = PA_R(0.5) * (P[a * PA_NX + b] + P[b * PA_NX + a]);
            P[a * PA_NX + b] = m;
            P[b * PA_NX + a] = m;
        }
    for (a = 0; a < PA_P; ++a)
        z[2 * PA_N + a] = clamp(z[2 * PA_N + a], cfg->lower[a], cfg->upper[a]);
    PA_PROJECT_PHYSICAL(z + 2 * PA_N);
}

static const pa_ops ekf_ops = {PA_EKF_NZ, 2 * PA_N, ekf_torque, ekf_deriv, ekf_discrete,
                               craig_predict,
                               ekf_reinit_joint, ekf_follow_reference, ekf_restart, ekf_update,
                               ekf_gate, 0, 0};

/* Between the full checks of pd_check_every: P finite with a positive diagonal (O(NX^2)).
 * In exact arithmetic the update removes only the accepted rows' information (S > 0) and the
 * prediction adds Ts Gw Q Gw^T >= 0, so P stays positive definite; the full factorisation
 * guards against rounding, which builds up over many samples, and a blow-up shows in the
 * diagonal at once. */
static int plausible_covariance(const pa_real P[])
{
    int a;
    if (!computed_finite(P, PA_NX * PA_NX)) return 0;
    for (a = 0; a < PA_NX; ++a)
        if (!(P[a * PA_NX + a] > 0)) return 0;
    return 1;
}

int PA_FN(ekf_init)(PA_FN(ekf) *c, const PA_FN(ekf_config) *cfg)
{
    pa_common cm;
    if (c == 0 || cfg == 0) return PA_ERR_CONFIG;
    cm = PA_COMMON(cfg);
    if (common_invalid(&cm, cfg->lower, cfg->upper)) return PA_ERR_CONFIG;
    if (!finite_positive(cfg->R, PA_N) || !finite_nonneg(cfg->Q1, PA_N)
        || !finite_nonneg(cfg->Q2, PA_P) || !finite_positive(cfg->P0, PA_NX)
        || !finite_nonneg(cfg->kp, PA_N) || !finite_nonneg(cfg->kv, PA_N)
        || !isfinite(cfg->gate_chi2) || cfg->pd_check_every < 0)
        return PA_ERR_CONFIG;
    c->cfg = *cfg;
    memset(&c->guard, 0, sizeof c->guard);
    c->steps = 0;
    c->errors = 0;
    c->cov_events = 0;
    c->cov_run = 0;
    return PA_FN(ekf_reset)(c, 0);
}

int PA_FN(ekf_reset)(PA_FN(ekf) *c, const pa_real y0[])
{
    int i;
    if (y0 != 0 && !all_finite(y0, PA_N)) return PA_ERR_INPUT;  /* previous state kept */
    zero(c->z, PA_EKF_NZ);
    for (i = 0; i < PA_N; ++i) c->z[i] = y0 != 0 ? y0[i] : PA_R(0.0);
    for (i = 0; i < PA_P; ++i) c->z[2 * PA_N + i] = c->cfg.theta0[i];
    for (i = 0; i < PA_NX; ++i) c->z[PA_NX + i * PA_NX + i] = c->cfg.P0[i];  /* P(0) diagonal */
    guard_reset(&c->guard, y0, c->cfg.theta0);
    c->cov_run = 0;
    return PA_OK;
}

PA_STEP_FN int PA_FN(ekf_step)(PA_FN(ekf) *c, const pa_real y[], const pa_real q_d[],
                               const pa_real qd_d[], const pa_real qdd_d[], pa_real tau[])
{
    const pa_common cm = PA_COMMON(&c->cfg);
    pa_real L[PA_NX * PA_NX];
    int a, status;
    c->steps++;
    status = guarded_step(c, &ekf_ops, &cm, c->z, &c->guard, y, q_d, qd_d, qdd_d, tau,
                          &c->errors);
    if (c->cfg.pd_check_every > 1 && c->steps % (unsigned long)c->cfg.pd_check_every != 0
            ? plausible_covariance(c->z + PA_NX) : positive_definite(c->z + PA_NX, L)) {
        c->cov_run = 0;
        return status;
    }
    c->cov_events++;                                            /* counted and reported */
    if (++c->cov_run > (unsigned long)c->cfg.reinit_after) {    /* P re-initialised from P0 */
        zero(c->z + PA_NX, PA_NX * PA_NX);
        for (a = 0; a < PA_NX; ++a) c->z[PA_NX + a * PA_NX + a] = c->cfg.P0[a];
        c->cov_run = 0;
        c->guard.recoveries++;
    }
    return status == PA_OK ? PA_WARN_COVARIANCE : status;
}
