/* pa_craig.h — Craig-Hsu-Sastry adaptive computed torque with the linear observer,
 * Eqs. (13)-(17) (included by pa_control_impl.h after pa_step.h). z = [q_hat, qd_hat, theta_hat]. */

/* (q, qdot) of the laws: q_hat, or the (gated) measurement with position_measured */
static PA_HOT const pa_real *craig_position(const PA_FN(craig_config) *cfg, const pa_inputs *in,
                                     const pa_real z[])
{
    return cfg->position_measured ? in->y : z;
}

/* Eq. (14): qdd* = qdd_d + Kv (qd_d - qd) + Kp (q_d - q); the EKF's law uses it too. */
static void servo_acceleration(const pa_real kp[], const pa_real kv[], const pa_inputs *in,
                               const pa_real q[], const pa_real qd[], pa_real v[])
{
    int i;
    for (i = 0; i < PA_N; ++i)
        v[i] = in->qdd_d[i] + kv[i] * (in->qd_d[i] - qd[i]) + kp[i] * (in->q_d[i] - q[i]);
}

static PA_HOT void craig_torque(const void *vc, pa_inputs *in, const pa_real z[], pa_real T[])
{
    const PA_FN(craig_config) *cfg = &((const PA_FN(craig) *)vc)->cfg;
    const pa_real *q = craig_position(cfg, in, z), *qd = z + PA_N, *theta = z + 2 * PA_N;
    pa_real v[PA_N];
    servo_acceleration(cfg->kp, cfg->kv, in, q, qd, v);
    computed_torque(q, qd, theta, v, T);                      /* Eq. (13) */
}

/* The observer's input u of Eq. (17): v = qdd* of Eq. (14), or for a rejected joint the
 * model's acceleration under the applied torque T (instead of assuming v is achieved: they
 * differ under saturation). */
static PA_HOT int craig_input(const PA_FN(craig_config) *cfg, const pa_inputs *in, const pa_real T[],
                       const pa_real z[], pa_real u[])
{
    const pa_real *q = craig_position(cfg, in, z), *qd = z + PA_N, *theta = z + 2 * PA_N;
    pa_real qdd_model[PA_N];
    int i, blind = 0;
    servo_acceleration(cfg->kp, cfg->kv, in, q, qd, u);
    for (i = 0; i < PA_N; ++i) blind |= !in->accept[i];
    if (!blind) return 0;
    if (forward_dynamics(q, qd, theta, T, qdd_model) != 0) return -1;
    for (i = 0; i < PA_N; ++i)
        if (!in->accept[i]) u[i] = qdd_model[i];
    return 0;
}

/* theta' of Eq. (15) at the observer's estimates with the acceleration estimate qdd (zero when
 * frozen). */
static PA_HOT int craig_adaptation(const PA_FN(craig_config) *cfg, const pa_inputs *in,
                            const pa_real z[], const pa_real qdd[], pa_real dtheta[])
{
    const pa_real *q = craig_position(cfg, in, z), *qd = z + PA_N, *theta = z + 2 * PA_N;
    pa_real E1[PA_N], ytw[PA_P];
    int i, j;
    for (i = 0; i < PA_N; ++i)
        E1[i] = (in->qd_d[i] - qd[i]) + cfg->psi[i] * (in->q_d[i] - q[i]);
    /* Y(q, qd, qdd)^T M^-1 E1 in one kernel; NaN when M is not positive definite */
    PA_REGRESSOR_TRANSPOSE_MINV(q, qd, qdd, theta, E1, ytw);
    if (!computed_finite(ytw, PA_P)) return -1;
    for (j = 0; j < PA_P; ++j)                                 /* Eq. (15) */
        dtheta[j] = in->frozen ? PA_R(0.0) : cfg->gamma[j] * ytw[j];
    return 0;
}

/* Eq. (17): q_hat' = qd_hat + K1 (y - q_hat), qd_hat' = u + K2 (y - q_hat) (a rejected joint:
 * u alone); Eq. (15) with qdd = qd_hat', "a copy of the qdot_hat' term". */
static PA_HOT int craig_deriv(const void *vc, const pa_inputs *in, const pa_real T[],
                       const pa_real z[], pa_real dz[])
{
    const PA_FN(craig_config) *cfg = &((const PA_FN(craig) *)vc)->cfg;
    pa_real u[PA_N];
    int i;
    if (craig_input(cfg, in, T, z, u) != 0) return -1;
    for (i = 0; i < PA_N; ++i) {
        const pa_real innov = in->y[i] - z[i];
        dz[i] = z[PA_N + i] + cfg->K1[i] * innov;
        dz[PA_N + i] = in->accept[i] ? u[i] + cfg->K2[i] * innov : u[i];
    }
    return craig_adaptation(cfg, in, z, dz + PA_N, dz + 2 * PA_N);
}

/* PA_INTEGRATOR_DISCRETE: Eq. (17) advanced exactly with y and u held (a rejected joint: on its
 * model alone, observer_advance); theta by one step of
 * Eq. (15) at the sample's midpoint observer state, (z_k + z_k+1) / 2, with the observer's mean
 * acceleration over the sample, (qd_hat_k+1 - qd_hat_k) / Ts: the law at z_k alone would see
 * the K2 innovation of a new sample at full size, where the observer absorbs most of it within
 * the period (with 12-bit noise on a SCARA, that made the estimates drift until M lost
 * definiteness). */
static PA_HOT int craig_discrete(const void *vc, const pa_inputs *in, const pa_real T[],
                          const pa_real z[], pa_real out[])
{
    const PA_FN(craig) *c = (const PA_FN(craig) *)vc;
    pa_real u[PA_N], qdd[PA_N], dtheta[PA_P], mid[PA_CR_NZ];
    int i;
    if (craig_input(&c->cfg, in, T, z, u) != 0) return -1;
    observer_advance(c->zoh, in->accept, c->cfg.Ts, z, z + PA_N, in->y, u, out, out + PA_N);
    for (i = 0; i < PA_N; ++i) {
        qdd[i] = (out[PA_N + i] - z[PA_N + i]) / c->cfg.Ts;
        mid[i] = PA_R(0.5) * (z[i] + out[i]);
        mid[PA_N + i] = PA_R(0.5) * (z[PA_N + i] + out[PA_N + i]);
    }
    memcpy(mid + 2 * PA_N, z + 2 * PA_N, sizeof(pa_real) * PA_P);
    if (craig_adaptation(&c->cfg, in, mid, qdd, dtheta) != 0) return -1;
    for (i = 0; i < PA_P; ++i) out[2 * PA_N + i] = z[2 * PA_N + i] + c->cfg.Ts * dtheta[i];
    return 0;
}

static PA_HOT void craig_predict(const void *vc, const pa_inputs *in, const pa_real z[], pa_real yhat[])
{
    (void)vc; (void)in;
    memcpy(yhat, z, sizeof(pa_real) * PA_N);                   /* q_hat */
}

/* shared by Craig and the EKF: z starts with [q_hat, qd_hat] */
static void position_reinit_joint(const void *vc, const pa_inputs *in, pa_real z[], int i,
                                  pa_real y)
{
    (void)vc; (void)in;
    z[i] = y;
}

static void position_follow_reference(const void *vc, const pa_inputs *in, pa_real z[],
                                      int i, pa_real pos)
{
    (void)vc;
    z[i] = pos;
    z[PA_N + i] = in->qd_d[i];
}

static void craig_restart(const void *vc, const pa_inputs *in, pa_real z[], const pa_real ypos[],
                          const pa_real theta[])
{
    (void)vc;
    memcpy(z, ypos, sizeof(pa_real) * PA_N);
    memcpy(z + PA_N, in->qd_d, sizeof(pa_real) * PA_N);        /* velocity of the reference */
    memcpy(z + 2 * PA_N, theta, sizeof(pa_real) * PA_P);
}

static PA_HOT void craig_update(const void *vc, pa_real z[])
{
    const PA_FN(craig_config) *cfg = &((const PA_FN(craig) *)vc)->cfg;
    int j;
    for (j = 0; j < PA_P; ++j) {                               /* reset, Eq. (16) */
        pa_real *th = &z[2 * PA_N + j];
        if (*th <= cfg->lower[j] - cfg->delta) *th = cfg->lower[j];
        if (*th >= cfg->upper[j] + cfg->delta) *th = cfg->upper[j];
    }
    PA_PROJECT_PHYSICAL(z + 2 * PA_N);
}

static const pa_ops craig_ops = {PA_CR_NZ, 2 * PA_N, craig_torque, craig_deriv, craig_discrete,
                                 craig_predict,
                                 position_reinit_joint, position_follow_reference,
                                 craig_restart, craig_update, 0, 1, 1};

int PA_FN(craig_init)(PA_FN(craig) *c, const PA_FN(craig_config) *cfg)
{
    pa_common cm;
    if (c == 0 || cfg == 0) return PA_ERR_CONFIG;
    cm = PA_COMMON_HELD(cfg);
    if (common_invalid(&cm, cfg->lower, cfg->upper)) return PA_ERR_CONFIG;
    if (!finite_positive(&cfg->delta, 1) || !finite_nonneg(cfg->gamma, PA_P)
        || !finite_nonneg(cfg->kp, PA_N) || !finite_nonneg(cfg->kv, PA_N)
        || !finite_nonneg(cfg->psi, PA_N) || !finite_nonneg(cfg->K1, PA_N)
        || !finite_nonneg(cfg->K2, PA_N)
        || (cfg->position_measured != 0 && cfg->position_measured != 1))
        return PA_ERR_CONFIG;
    c->cfg = *cfg;
    observer_zoh(cfg->K1, cfg->K2, cfg->Ts, c->zoh);
    if (!all_finite(c->zoh, 8 * PA_N)) return PA_ERR_CONFIG;
    memset(&c->guard, 0, sizeof c->guard);
    c->steps = 0;
    c->errors = 0;
    return PA_FN(craig_reset)(c, 0);
}

int PA_FN(craig_reset)(PA_FN(craig) *c, const pa_real y0[])
{
    pa_real z[PA_CR_NZ];
    int i;
    for (i = 0; i < PA_N; ++i) {
        z[i] = y0 != 0 ? y0[i] : PA_R(0.0);                    /* q_hat(0) = y(0), at rest */
        z[PA_N + i] = PA_R(0.0);
    }
    for (i = 0; i < PA_P; ++i) z[2 * PA_N + i] = c->cfg.theta0[i];
    if (!all_finite(z, PA_CR_NZ)) return PA_ERR_INPUT;         /* previous state kept */
    memcpy(c->z, z, sizeof z);
    guard_reset(&c->guard, y0, c->cfg.theta0);
    return PA_OK;
}

PA_STEP_FN int PA_FN(craig_step)(PA_FN(craig) *c, const pa_real y[], const pa_real q_d[],
                                 const pa_real qd_d[], const pa_real qdd_d[], pa_real tau[])
{
    const pa_common cm = PA_COMMON_HELD(&c->cfg);
    c->steps++;
    return guarded_step(c, &craig_ops, &cm, c->z, &c->guard, y, q_d, qd_d, qdd_d, tau,
                        &c->errors);
}
