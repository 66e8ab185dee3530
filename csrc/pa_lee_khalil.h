/* pa_lee_khalil.h — Lee-Khalil adaptive output feedback, Eqs. (9)-(12) (included by
 * pa_control_impl.h after pa_step.h). z = [e_hat, edot_hat, theta_hat], e = q - q_d. */

/* The law's results in one buffer of PA_LAW_SIZE: T^s, Y^T (edot + lambda e) (P), then M and
 * h = C qdot_hat + G + friction at (q_hat, qdot_hat) for the observer's model. */
#define LK_YTW(law) ((law) + PA_N)
#define LK_M(law) ((law) + PA_N + PA_P)
#define LK_H(law) ((law) + PA_N + PA_P + PA_N * PA_N)

/* Eq. (9) with the observer's estimates into law: T^s, the regressor product that Eq. (10)
 * uses and the model of Eq. (12) at q_hat; returns 1 if T^s saturated. Both products of Y(q_hat, qdot_r, qd_d, qdd_d), M
 * and h come from one kernel (one evaluation of sin/cos and the kinematics at q_hat). */
static PA_HOT int lk_law(const PA_FN(lk_config) *cfg, const pa_inputs *in, const pa_real z[],
                  pa_real law[])
{
    const pa_real *e = z, *edot = z + PA_N, *theta = z + 2 * PA_N;
    pa_real q_hat[PA_N], qdot_r[PA_N], qdot_hat[PA_N], w[PA_N], norm2 = PA_R(0.0), lam;
    pa_real *T = law;
    int i, saturated = 0;
    for (i = 0; i < PA_N; ++i) norm2 += e[i] * e[i];
    lam = cfg->lambda0 / (PA_R(1.0) + PA_SQRT(norm2));        /* lambda = lambda0/(1 + |e|) */
    for (i = 0; i < PA_N; ++i) {
        q_hat[i] = in->q_d[i] + e[i];
        qdot_hat[i] = in->qd_d[i] + edot[i];
        qdot_r[i] = qdot_hat[i] - lam * e[i];                  /* qdot_r = qdot - lambda e */
        w[i] = edot[i] + lam * e[i];
    }
    /* Y theta (+ tau0) = M qdd_d + C(q, qdot_r) qd_d + G, Y^T w, M(q_hat), h(q_hat, qdot_hat) */
    PA_PRODUCTS_DYNAMICS(q_hat, qdot_r, in->qd_d, in->qdd_d, theta, w, qdot_hat, T, LK_YTW(law),
                         LK_M(law), LK_H(law));
    for (i = 0; i < PA_N; ++i) {
        T[i] -= cfg->kv[i] * edot[i] + cfg->kp[i] * e[i];
        if (T[i] > cfg->saturation[i]) { T[i] = cfg->saturation[i]; saturated = 1; } /* T^s */
        if (T[i] < -cfg->saturation[i]) { T[i] = -cfg->saturation[i]; saturated = 1; }
    }
    return saturated;
}

/* theta' of Eq. (10) (projected; zero when frozen) into dtheta, and the observer's input
 * u = qdd_hat - qdd_d of Eq. (12): the estimated forward dynamics M^-1 (T^s - h) under T^s of
 * Eq. (9) at the observer's own state (not the held torque: in sampled mode they differ). */
static PA_HOT int lk_rates(const PA_FN(lk_config) *cfg, const pa_inputs *in, const pa_real z[],
                    pa_real dtheta[], pa_real u[])
{
    const pa_real *theta = z + 2 * PA_N;
    pa_real own[PA_LAW_SIZE], L[PA_N * PA_N], qdd_hat[PA_N];
    const pa_real *law = in->law_at == z ? in->law : own;   /* lk_torque's law at this state */
    const pa_real *Tsat = law, *ytw = LK_YTW(law), *h = LK_H(law);
    int i, j;
    if (law == own) (void)lk_law(cfg, in, z, own);
    for (j = 0; j < PA_P; ++j) {                               /* Eq. (10) */
        const pa_real phi = -ytw[j];                           /* -Y^T (edot + lambda e) */
        pa_real rate = cfg->gamma[j] * phi;
        if (theta[j] >= cfg->upper[j] && phi > 0)
            rate = cfg->gamma[j] * (PA_R(1.0) + (cfg->upper[j] - theta[j]) / cfg->delta) * phi;
        if (theta[j] <= cfg->lower[j] && phi < 0)
            rate = cfg->gamma[j] * (PA_R(1.0) + (theta[j] - cfg->lower[j]) / cfg->delta) * phi;
        dtheta[j] = in->frozen ? PA_R(0.0) : rate;
    }
    memcpy(L, LK_M(law), sizeof L);
    for (i = 0; i < PA_N; ++i) qdd_hat[i] = Tsat[i] - h[i];
    if (pa_ldlt(PA_N, L) != 0) return -1;                      /* M(q_hat) not positive definite */
    pa_ldlt_solve(PA_N, L, 1, qdd_hat);
    if (!all_finite(qdd_hat, PA_N)) return -1;
    for (i = 0; i < PA_N; ++i) u[i] = qdd_hat[i] - in->qdd_d[i];
    return 0;
}

/* Eqs. (10)-(12): x1_hat' = x2_hat + g1 (x1 - x1_hat), x2_hat' = g2 (x1 - x1_hat) + u. */
static PA_HOT int lk_deriv(const void *vc, const pa_inputs *in, const pa_real T[], const pa_real z[],
                    pa_real dz[])
{
    const PA_FN(lk) *c = (const PA_FN(lk) *)vc;
    pa_real u[PA_N];
    int i;
    (void)T;  /* Eq. (12) drives the observer with T^s at the observer's own state */
    if (lk_rates(&c->cfg, in, z, dz + 2 * PA_N, u) != 0) return -1;
    for (i = 0; i < PA_N; ++i) {                               /* Eqs. (11)-(12) */
        const pa_real innov = (in->y[i] - in->q_d[i]) - z[i];
        dz[i] = z[PA_N + i] + c->gain1[i] * innov;
        dz[PA_N + i] = c->gain2[i] * innov + u[i];
    }
    return 0;
}

/* PA_INTEGRATOR_DISCRETE: the observer of Eqs. (11)-(12) advanced exactly with x1 and u held (a
 * rejected joint's x1 is its prediction: it keeps following the reference with its error),
 * theta by one Euler step of Eq. (10). */
static PA_HOT int lk_discrete(const void *vc, const pa_inputs *in, const pa_real T[],
                       const pa_real z[], pa_real out[])
{
    const PA_FN(lk) *c = (const PA_FN(lk) *)vc;
    pa_real u[PA_N], x1[PA_N], dtheta[PA_P];
    int i;
    (void)T;
    if (lk_rates(&c->cfg, in, z, dtheta, u) != 0) return -1;
    for (i = 0; i < PA_N; ++i) x1[i] = in->y[i] - in->q_d[i];
    observer_advance(c->zoh, 0, c->cfg.Ts, z, z + PA_N, x1, u, out, out + PA_N);
    for (i = 0; i < PA_P; ++i) out[2 * PA_N + i] = z[2 * PA_N + i] + c->cfg.Ts * dtheta[i];
    return 0;
}

/* Eq. (9); T^s and Y^T (edot + lambda e) are left in in->law for the step's first evaluation
 * at z; in->law_saturated says whether T^s saturated. */
static PA_HOT void lk_torque(const void *vc, pa_inputs *in, const pa_real z[], pa_real T[])
{
    in->law_saturated = lk_law(&((const PA_FN(lk) *)vc)->cfg, in, z, in->law);
    memcpy(T, in->law, sizeof(pa_real) * PA_N);
    in->law_at = z;
}

static PA_HOT void lk_predict(const void *vc, const pa_inputs *in, const pa_real z[], pa_real yhat[])
{
    int i;
    (void)vc;
    for (i = 0; i < PA_N; ++i) yhat[i] = in->q_d[i] + z[i];    /* q_hat = q_d + e_hat */
}

static void lk_reinit_joint(const void *vc, const pa_inputs *in, pa_real z[], int i, pa_real y)
{
    (void)vc;
    z[i] = y - in->q_d[i];
}

static void lk_follow_reference(const void *vc, const pa_inputs *in, pa_real z[], int i,
                                pa_real pos)
{
    (void)vc;
    z[i] = pos - in->q_d[i];
    z[PA_N + i] = PA_R(0.0);                                   /* edot_hat = 0: qd_d */
}

static void lk_restart(const void *vc, const pa_inputs *in, pa_real z[], const pa_real ypos[],
                       const pa_real theta[])
{
    int i;
    (void)vc;
    for (i = 0; i < PA_N; ++i) {
        z[i] = ypos[i] - in->q_d[i];
        z[PA_N + i] = PA_R(0.0);                               /* velocity of the reference */
    }
    memcpy(z + 2 * PA_N, theta, sizeof(pa_real) * PA_P);
}

/* Eq. (10) keeps theta_hat in [a - delta, b + delta] in continuous time; the clip keeps the
 * sampled-data step inside it too. */
static PA_HOT void lk_update(const void *vc, pa_real z[])
{
    const PA_FN(lk_config) *cfg = &((const PA_FN(lk) *)vc)->cfg;
    int j;
    for (j = 0; j < PA_P; ++j)
        z[2 * PA_N + j] = clamp(z[2 * PA_N + j], cfg->lower[j] - cfg->delta,
                                cfg->upper[j] + cfg->delta);
    PA_PROJECT_PHYSICAL(z + 2 * PA_N);
}

static const pa_ops lk_ops = {PA_LK_NZ, 2 * PA_N, lk_torque, lk_deriv, lk_discrete, lk_predict,
                              lk_reinit_joint, lk_follow_reference, lk_restart, lk_update, 0, 1,
                              1};

int PA_FN(lk_init)(PA_FN(lk) *c, const PA_FN(lk_config) *cfg)
{
    pa_common cm;
    int i;
    if (c == 0 || cfg == 0) return PA_ERR_CONFIG;
    cm = PA_COMMON_HELD(cfg);
    if (common_invalid(&cm, cfg->lower, cfg->upper)) return PA_ERR_CONFIG;
    if (!finite_positive(&cfg->epsilon, 1) || !finite_positive(&cfg->delta, 1)
        || !finite_positive(&cfg->lambda0, 1) || !finite_nonneg(cfg->gamma, PA_P)
        || !finite_positive(cfg->saturation, PA_N) || !finite_positive(cfg->L1, PA_N)
        || !finite_positive(cfg->L2, PA_N) || !finite_nonneg(cfg->kp, PA_N)
        || !finite_nonneg(cfg->kv, PA_N))
        return PA_ERR_CONFIG;
    c->cfg = *cfg;
    for (i = 0; i < PA_N; ++i) {
        c->gain1[i] = cfg->L1[i] / cfg->epsilon;
        c->gain2[i] = cfg->L2[i] / (cfg->epsilon * cfg->epsilon);
    }
    if (!all_finite(c->gain1, PA_N) || !all_finite(c->gain2, PA_N)) return PA_ERR_CONFIG;
    observer_zoh(c->gain1, c->gain2, cfg->Ts, c->zoh);
    if (!all_finite(c->zoh, 8 * PA_N)) return PA_ERR_CONFIG;
    memset(&c->guard, 0, sizeof c->guard);
    c->steps = 0;
    c->errors = 0;
    return PA_FN(lk_reset)(c, 0, 0);
}

int PA_FN(lk_reset)(PA_FN(lk) *c, const pa_real y0[], const pa_real q_d0[])
{
    pa_real z[PA_LK_NZ];
    int i;
    for (i = 0; i < PA_N; ++i) {
        z[i] = (y0 != 0 && q_d0 != 0) ? y0[i] - q_d0[i] : PA_R(0.0);  /* x1_hat = e(0) */
        z[PA_N + i] = PA_R(0.0);
    }
    for (i = 0; i < PA_P; ++i) z[2 * PA_N + i] = c->cfg.theta0[i];
    if (!all_finite(z, PA_LK_NZ) || (y0 != 0 && !all_finite(y0, PA_N)))
        return PA_ERR_INPUT;                                   /* previous state kept */
    memcpy(c->z, z, sizeof z);
    guard_reset(&c->guard, y0, c->cfg.theta0);
    return PA_OK;
}

PA_STEP_FN int PA_FN(lk_step)(PA_FN(lk) *c, const pa_real y[], const pa_real q_d[],
                              const pa_real qd_d[], const pa_real qdd_d[], pa_real tau[])
{
    const pa_common cm = PA_COMMON_HELD(&c->cfg);
    c->steps++;
    return guarded_step(c, &lk_ops, &cm, c->z, &c->guard, y, q_d, qd_d, qdd_d, tau, &c->errors);
}
