/* pa_step.h — the step machinery shared by the three controllers (included by pa_control_impl.h).
 *
 * Sampled-data semantics (identical to pyadapt.controllers.base, the Python reference), one call of a
 * controller's *_step per sample k with the measurement y_k and the reference r_k:
 *
 *  1. Reference. A non-finite reference: PA_ERR_INPUT; the torque is the gravity hold (below),
 *     the state is not touched.
 *  2. Measurement gate, per joint i: y_i is accepted when it is finite, inside [y_min_i, y_max_i]
 *     (when y_min_i < y_max_i), within y_jump_i of the controller's predicted position
 *     (when y_jump_i > 0) and not stuck (when y_stuck_i > 0: a reading that has not changed by
 *     a single bit while the reference moved by more than y_stuck_i since the reading was last
 *     explained: by a change, or by the reference coming towards it from further than y_stuck_i
 *     (for at most reinit_after unchanged samples);
 *     found stuck after accepted samples, the joint is re-anchored where the reference took it:
 *     position := the frozen reading + the reference's motion since then, velocity := qd_d;
 *     when that reading moves again, finite, in range and within y_jump of the previous
 *     sample, the joint restarts from it, even beyond y_jump of the prediction: the arm drifted
 *     while it was blind; counted in recoveries); likewise a joint back from a dropout (a
 *     non-finite sample since its last accepted one) restarts from its second
 *     plausible sample in a row within y_jump of the first when that lies beyond y_jump of the
 *     prediction (counted in recoveries);
 *     the EKF adds a chi-square gate on the accepted rows. A rejected
 *     joint's measurement is replaced by the prediction (zero innovation: the observer runs on
 *     its model), and the adaptation is frozen for the sample: the estimate is not updated by
 *     it. After more than reinit_after consecutive rejections of a joint whose sample is finite
 *     and in range, that joint's position estimate is re-initialised from the measurement
 *     (counted in recoveries) and the sample is accepted. Status PA_WARN_OUTLIER. Lee-Khalil and
 *     Craig also re-sync a joint at its first accepted sample after a run of rejections: its
 *     position estimate, extrapolated blind over the run, is set to the measurement (velocity
 *     kept), so the observer does not absorb the accumulated error in one high-gain sample
 *     (the EKF does not: its covariance grew over the run, and its gain already trusts y).
 *  3. Torque. T_k = saturate(law(z_k, y_k, r_k)) at the actuator limits, held over the sample.
 *     If it is not finite, the gravity hold is returned instead. If the limits clip it, the
 *     adaptation of Lee-Khalil and Craig (laws that assume the law's torque is applied) is
 *     frozen for the sample; the EKF's model takes the applied torque and keeps estimating.
 *     With saturation_hold > 0 (Lee-Khalil, Craig; 0, the paper's laws, in a zero-filled
 *     config; the generated <name>_defaults.c set 4 loop time constants) a sample on which
 *     Lee-Khalil's law saturates T^s, Eq. (9), counts as clipped too, and the adaptation stays
 *     frozen for the saturation_hold samples after a clipped one (rejected samples count; a
 *     re-initialisation does not end the hold, reset does): the error the clipping left
 *     decays over the loop's settling time, and a law that adapted on it would learn the
 *     clipping, not the parameters.
 *  4. State. z_{k+1} = discrete_update(RK4 step of length Ts of dz/dt = derivative(z, y_k, r_k,
 *     T_k)), y_k, r_k and T_k held; with integrator = PA_INTEGRATOR_DISCRETE the controller's
 *     discrete step (one model evaluation) replaces the RK4 step. If a stage fails (estimated
 *     M not positive definite, a non-finite value), or the new position estimate of an accepted joint lies more than
 *     2 y_jump from its measurement (the step blew up: e.g. an EKF gain grown during a dropout
 *     beyond RK4's stability region), the step is retried with the adaptation frozen (theta kept); if that
 *     fails too, the observer is re-initialised from the measurement: positions from the
 *     accepted samples, a rejected joint's from its prediction (else, not finite or out of
 *     range, its last accepted sample), velocities from the reference, theta from
 *     the last good parameters (the theta at the start of the last normal step; the initial
 *     estimate theta0 after more than reinit_after consecutive failures), the EKF covariance from
 *     P0. Status PA_ERR_STATE; the torque is T_k of item 3.
 *  Gravity hold: T = G(y_last, theta_good), saturated, where y_last is the last accepted
 *  measurement and theta_good the last good parameters; zero if even that is not finite.
 *  Status precedence: PA_ERR_STATE > PA_WARN_OUTLIER > PA_WARN_COVARIANCE > PA_OK.
 *
 * Invariants: the committed state z is always finite; no non-finite number leaves a step; no
 * heap, no recursion, no VLAs; every loop is bounded by PA_N, PA_P or PA_NX.
 */

/* One function per controller step. The machinery calls a controller through its pa_ops table;
 * where the compiler has the attributes (GCC, Clang), PA_STEP_FN (on the *_step functions)
 * inlines everything a step calls in this translation unit (guarded_step, advance, rk4) and
 * PA_HOT (on the callbacks of the normal path and their helpers) lets the table's constant
 * function pointers be inlined as well, so the small loops unroll in place. rk4 and
 * guarded_step have one call site of each callback, so each is inlined once. Measured by
 * callgrind: 21-25 % fewer instructions in the Lee-Khalil and Craig steps of planar2 and
 * Carleton, 4-10 % in their EKF, 1-4 % on the UR5 and the Panda. The model kernels are in
 * <name>_model.c and stay calls; semantics unchanged. Either macro may be defined beforehand
 * (e.g. empty, -DPA_STEP_FN=) to override it. */
#if !defined(PA_STEP_FN) && defined(__has_attribute)
#if __has_attribute(flatten)
#define PA_STEP_FN __attribute__((flatten))
#endif
#endif
#if !defined(PA_HOT) && defined(__has_attribute)
#if __has_attribute(always_inline)
#define PA_HOT inline __attribute__((always_inline))
#endif
#endif
#ifndef PA_STEP_FN
#define PA_STEP_FN
#endif
#ifndef PA_HOT
#define PA_HOT inline
#endif

#define PA_LK_NZ (2 * PA_N + PA_P)
#define PA_CR_NZ (2 * PA_N + PA_P)
#define PA_EKF_NZ (PA_NX + PA_NX * PA_NX)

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

/* all_finite for values a step computed itself (its new state, long products), without a
 * branch per element: x - x is a zero for a finite x (-0 when rounding down) and NaN for an
 * infinite or NaN one, and sums of zeros stay zero, so the sums are NaN exactly when some v[i]
 * is not finite; the four partial sums vectorise. Not for the caller's inputs: inf - inf raises
 * FE_INVALID, which the test per element does not (an infinite value computed here has already
 * raised FE_OVERFLOW or FE_DIVBYZERO). Short vectors (n is a constant where this is inlined)
 * keep the test per element, which is cheaper there. */
static int computed_finite(const pa_real v[], int n)
{
    pa_real s0 = PA_R(0.0), s1 = PA_R(0.0), s2 = PA_R(0.0), s3 = PA_R(0.0);
    int i = 0;
    if (n < 8) return all_finite(v, n);
    for (; i + 3 < n; i += 4) {
        s0 += v[i] - v[i];
        s1 += v[i + 1] - v[i + 1];
        s2 += v[i + 2] - v[i + 2];
        s3 += v[i + 3] - v[i + 3];
    }
    for (; i < n; ++i) s0 += v[i] - v[i];
    return isfinite((s0 + s1) + (s2 + s3));
}

/* Component-wise saturation at +-limit; a limit <= 0 means none. Returns 1 if it clipped. */
static int saturate(pa_real T[], const pa_real limit[])
{
    int i, clipped = 0;
    for (i = 0; i < PA_N; ++i) {
        if (limit[i] > 0) {
            if (T[i] > limit[i]) { T[i] = limit[i]; clipped = 1; }
            if (T[i] < -limit[i]) { T[i] = -limit[i]; clipped = 1; }
        }
    }
    return clipped;
}

static void zero(pa_real v[], int n)
{
    int i;
    for (i = 0; i < n; ++i) v[i] = PA_R(0.0);
}

static pa_real magnitude(pa_real x)
{
    return x < 0 ? -x : x;
}

static pa_real clamp(pa_real x, pa_real lo, pa_real hi)
{
    const pa_real y = x < lo ? lo : x;       /* two selects (NaN stays NaN): they vectorise */
    return y > hi ? hi : y;
}

/* What the control law leaves for the state update at the same state (Lee-Khalil: T^s, the
 * product Y^T (edot + lambda e), and M and h of its observer's model), so the torque and the
 * first evaluation of the step share one law. */
#define PA_LAW_SIZE (PA_N + PA_P + PA_N * PA_N + PA_N)

/* Reference and (gated) measurement held over one sample. */
typedef struct {
    const pa_real *y, *q_d, *qd_d, *qdd_d;
    const int *accept;     /* per joint: 1 the sample was accepted, 0 replaced by the prediction */
    int frozen;            /* 1: adaptation frozen for this sample (theta' = 0) */
    int law_saturated;     /* set by the torque: the law saturated its own output (T^s) */
    const pa_real *law_at; /* the state the torque's law was evaluated at (0: none) */
    pa_real *law;          /* that law's results, PA_LAW_SIZE values */
} pa_inputs;

/* The configuration every controller shares (pointers into its own config struct). */
typedef struct {
    const pa_real *torque_limit, *y_min, *y_max, *y_jump, *y_stuck, *theta0;
    pa_real Ts;
    long reinit_after;
    int integrator;
    long saturation_hold;  /* Lee-Khalil and Craig set it from their configs; 0 otherwise */
} pa_common;

/* The shared fields of any controller config struct (each has them under these names);
 * PA_COMMON_HELD for the configs with a saturation_hold (Lee-Khalil, Craig). */
#define PA_COMMON_WITH(cfg, hold)                                                      \
    ((pa_common){(cfg)->torque_limit, (cfg)->y_min, (cfg)->y_max, (cfg)->y_jump,    \
                 (cfg)->y_stuck, (cfg)->theta0, (cfg)->Ts, (cfg)->reinit_after,     \
                 (cfg)->integrator, (hold)})
#define PA_COMMON(cfg) PA_COMMON_WITH(cfg, 0)
#define PA_COMMON_HELD(cfg) PA_COMMON_WITH(cfg, (cfg)->saturation_hold)

/* ctx: the controller (its config and precomputed gains). */
typedef int (*pa_deriv_fn)(const void *ctx, const pa_inputs *in, const pa_real T[],
                           const pa_real z[], pa_real dz[]);
/* the law may leave its results in in->law and set in->law_at = z */
typedef void (*pa_torque_fn)(const void *ctx, pa_inputs *in, const pa_real z[], pa_real T[]);

/* What a controller plugs into guarded_step. */
typedef struct {
    int nz;                       /* size of z */
    int theta_at;                 /* offset of theta in z */
    pa_torque_fn torque;          /* the control law */
    pa_deriv_fn derivative;       /* dz/dt */
    pa_deriv_fn discrete;         /* PA_INTEGRATOR_DISCRETE: the state after one sample */
    /* predicted position of every joint at this sample */
    void (*predict)(const void *ctx, const pa_inputs *in, const pa_real z[], pa_real yhat[]);
    /* set joint i's position estimate to y (velocity kept) */
    void (*reinit_joint)(const void *ctx, const pa_inputs *in, pa_real z[], int i, pa_real y);
    /* joint i's position estimate := pos, its velocity := the reference's (a stuck reading) */
    void (*follow_reference)(const void *ctx, const pa_inputs *in, pa_real z[], int i,
                             pa_real pos);
    /* re-initialise the whole state: positions ypos, velocities from the reference, theta */
    void (*restart)(const void *ctx, const pa_inputs *in, pa_real z[], const pa_real ypos[],
                    const pa_real theta[]);
    /* instantaneous update after the RK4 step (reset, clipping, symmetrising) */
    void (*update)(const void *ctx, pa_real z[]);
    /* optional joint gate on the accepted rows (EKF chi-square); 1: accept them */
    int (*gate)(const void *ctx, const pa_real z[], const pa_real y[], const pa_real yhat[],
                const int accept[]);
    /* 1: the first accepted sample after rejections re-syncs the joint (reinit_joint) */
    int resync;
    /* 1: the adaptation law assumes the law's torque is applied: frozen when it saturates */
    int law_torque;
} pa_ops;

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

/* Is the symmetric NX x NX matrix A positive definite? Cholesky of A's lower triangle into work
 * (A is read, not copied), with dot. Not pa_ldlt: its loops are the ones the generated
 * kernels' op counts are stated for, and for NX up to ~60 the four partial sums here halve the
 * time of the EKF's check of P. */
static int positive_definite(const pa_real A[], pa_real work[])
{
    int i, j;
    for (j = 0; j < PA_NX; ++j) {
        pa_real *lj = work + j * PA_NX;
        const pa_real s = A[j * PA_NX + j] - dot(j, lj, lj);
        pa_real inv;
        if (!(s > 0) || !isfinite(s)) return 0;
        inv = PA_R(1.0) / PA_SQRT(s);
        for (i = j + 1; i < PA_NX; ++i) {
            pa_real *li = work + i * PA_NX;
            li[j] = (A[i * PA_NX + j] - dot(j, li, lj)) * inv;
        }
    }
    return 1;
}

/* Classical RK4 step of length h for a state of size n <= PA_EKF_NZ; -1 if a stage fails (out
 * is then undefined). One call site of f for the four stages (so that an inlined f is inlined
 * once); out holds the sum k1 + 2 k2 + 2 k3 until the last stage. */
static int rk4(pa_deriv_fn f, const void *ctx, const pa_inputs *in, const pa_real T[],
               const pa_real z[], int n, int theta_at, pa_real h, pa_real out[])
{
    pa_real k[PA_EKF_NZ], tmp[PA_EKF_NZ];
    int i, s;
    const pa_real half = PA_R(0.5) * h;
    (void)theta_at;
    for (s = 0; s < 4; ++s) {                                         /* k1 .. k4 */
        if (s > 0) PA_PROJECT_PHYSICAL(tmp + theta_at);   /* the stages' model is physical too */
        if (f(ctx, in, T, s == 0 ? z : tmp, k) != 0) return -1;
        if (s == 3) break;
        for (i = 0; i < n; ++i) {
            out[i] = s == 0 ? k[i] : out[i] + PA_R(2.0) * k[i];
            tmp[i] = z[i] + (s < 2 ? half : h) * k[i];              /* the next stage's state */
        }
    }
    for (i = 0; i < n; ++i) out[i] = z[i] + (h / PA_R(6.0)) * (out[i] + k[i]);
    return computed_finite(out, n) ? 0 : -1;
}

/* One sample of the state: RK4 of the derivative, or the controller's discrete step. */
static int advance(const pa_ops *ops, const void *ctx, const pa_common *cm, const pa_inputs *in,
                   const pa_real T[], const pa_real z[], pa_real out[])
{
    if (cm->integrator == PA_INTEGRATOR_DISCRETE)
        return ops->discrete(ctx, in, T, z, out) == 0 && computed_finite(out, ops->nz) ? 0 : -1;
    return rk4(ops->derivative, ctx, in, T, z, ops->nz, ops->theta_at, cm->Ts, out);
}

/* e^X of a 4 x 4 matrix (row-major, overwritten by the result) by scaling and squaring of a
 * Taylor series in Horner form, as pyadapt.integrate.expm_small: X / 2^s with inf-norm <= 1/2,
 * PA_EXPM_TERMS terms (truncation < 1e-19), then s squarings. Used at init only. */
#define PA_EXPM_TERMS 16
static void expm4(pa_real X[16])
{
    pa_real Y[16], E[16], T[16], norm = PA_R(0.0), scale = PA_R(1.0);
    int i, j, k, t, s = 0;
    for (i = 0; i < 4; ++i) {
        pa_real r = PA_R(0.0);
        for (j = 0; j < 4; ++j) r += magnitude(X[i * 4 + j]);
        if (r > norm) norm = r;
    }
    while (norm > PA_R(0.5) && s < 60) {
        norm *= PA_R(0.5);
        scale *= PA_R(0.5);
        s++;
    }
    for (i = 0; i < 16; ++i) {
        Y[i] = X[i] * scale;
        E[i] = (i % 5 == 0) ? PA_R(1.0) : PA_R(0.0);
    }
    for (t = PA_EXPM_TERMS; t >= 1; --t) {                      /* E = I + Y E / t */
        for (i = 0; i < 4; ++i)
            for (j = 0; j < 4; ++j) {
                pa_real acc = PA_R(0.0);
                for (k = 0; k < 4; ++k) acc += Y[i * 4 + k] * E[k * 4 + j];
                T[i * 4 + j] = (i == j ? PA_R(1.0) : PA_R(0.0)) + acc / (pa_real)t;
            }
        memcpy(E, T, sizeof E);
    }
    for (t = 0; t < s; ++t) {                                  /* E = E E */
        for (i = 0; i < 4; ++i)
            for (j = 0; j < 4; ++j) {
                pa_real acc = PA_R(0.0);
                for (k = 0; k < 4; ++k) acc += E[i * 4 + k] * E[k * 4 + j];
                T[i * 4 + j] = acc;
            }
        memcpy(E, T, sizeof E);
    }
    memcpy(X, E, sizeof E);
}

/* Per joint, zoh[8 i ..] = (Phi, Gamma) row-major of the observer a' = b + g1 (m - a),
 * b' = g2 (m - a) + u with m and u held over h: [a, b]+ = Phi [a, b] + Gamma [m, u] exactly
 * (as pyadapt.integrate.observer_zoh: the exponential in t / h and h b, where it is O(1)). */
static void observer_zoh(const pa_real g1[], const pa_real g2[], pa_real h, pa_real zoh[])
{
    int i;
    for (i = 0; i < PA_N; ++i) {
        const pa_real al = g1[i] * h, be = g2[i] * h * h;
        pa_real X[16];
        pa_real *o = zoh + 8 * i;
        zero(X, 16);
        X[0] = -al; X[1] = PA_R(1.0); X[2] = al;               /* [[A, B], [0, 0]] */
        X[4] = -be; X[6] = be; X[7] = PA_R(1.0);
        expm4(X);
        o[0] = X[0]; o[1] = X[1] * h; o[2] = X[4] / h; o[3] = X[5];            /* Phi */
        o[4] = X[2]; o[5] = X[3] * h * h; o[6] = X[6] / h; o[7] = X[7] * h;    /* Gamma */
    }
}

/* One sample of the discretised observers: (a, b) <- Phi (a, b) + Gamma (m, u), per joint. With
 * accept given (Craig), a joint whose sample was rejected has no innovation and runs on its
 * model, a' = b, b' = u (the double integrator's exact step), instead of being pulled toward its
 * frozen prediction (Lee-Khalil passes 0: its state is the tracking error, and the pull toward
 * the frozen error is the blind joint following the reference). */
static void observer_advance(const pa_real zoh[], const int *accept, pa_real h,
                             const pa_real a[], const pa_real b[], const pa_real m[],
                             const pa_real u[], pa_real a_new[], pa_real b_new[])
{
    int i;
    for (i = 0; i < PA_N; ++i) {
        const pa_real *o = zoh + 8 * i;
        if (accept == 0 || accept[i]) {
            a_new[i] = o[0] * a[i] + o[1] * b[i] + o[4] * m[i] + o[5] * u[i];
            b_new[i] = o[2] * a[i] + o[3] * b[i] + o[6] * m[i] + o[7] * u[i];
        } else {
            a_new[i] = a[i] + h * b[i] + (PA_R(0.5) * h * h) * u[i];
            b_new[i] = b[i] + h * u[i];
        }
    }
}

/* qdd = M^-1 (T - C qd - G - friction) at (q, qd, theta) through the generated ekf_f kernel. */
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

/* Computed torque, Eq. (13): T = M(q) v + C(q, qd) qd + G(q) + friction(qd) at theta, the same
 * model torque as the plant's and the Python reference's (model.bias). */
static void computed_torque(const pa_real q[], const pa_real qd[], const pa_real theta[],
                            const pa_real v[], pa_real T[])
{
    PA_MODEL_TORQUE(q, qd, v, theta, T);    /* one kernel: for serial robots the RNEA at theta */
}

/* Gravity hold: G(y_last, theta_good), saturated; zero if not finite. */
static void hold_torque(const pa_common *cm, const PA_FN(guard) *g, pa_real tau[])
{
    PA_GRAVITY(g->y_last, g->theta_good, tau);
    saturate(tau, cm->torque_limit);
    if (!all_finite(tau, PA_N)) zero(tau, PA_N);
}

static int in_range(const pa_common *cm, int i, pa_real y)
{
    return !(cm->y_min[i] < cm->y_max[i]) || (y >= cm->y_min[i] && y <= cm->y_max[i]);
}

/* The guard's part of a reset: the last accepted measurement y0 (or zero), theta0 as the last
 * good parameters, no runs of rejections or failures; counters are kept. */
static void guard_reset(PA_FN(guard) *g, const pa_real y0[], const pa_real theta0[])
{
    int i;
    for (i = 0; i < PA_N; ++i) {
        g->y_last[i] = y0 != 0 ? y0[i] : PA_R(0.0);
        g->reject_run[i] = 0;
        g->stuck[i] = 0;
        g->lost[i] = 0;
        g->same_run[i] = 0;
        g->y_raw[i] = (pa_real)NAN;                             /* the first sample "changes" */
        g->ref_at_change[i] = PA_R(0.0);
    }
    memcpy(g->theta_good, theta0, sizeof g->theta_good);
    g->fail_run = 0;
    g->hold_run = 0;
}

/* Checks of the shared configuration fields (init): 0 when valid. */
static int common_invalid(const pa_common *cm, const pa_real lower[], const pa_real upper[])
{
    int i;
    if (!(cm->Ts > 0) || !isfinite(cm->Ts) || cm->reinit_after < 1 || cm->saturation_hold < 0)
        return 1;
    if (cm->integrator != PA_INTEGRATOR_RK4 && cm->integrator != PA_INTEGRATOR_DISCRETE) return 1;
    for (i = 0; i < PA_N; ++i)
        if (!isfinite(cm->torque_limit[i]) || !isfinite(cm->y_min[i]) || !isfinite(cm->y_max[i])
            || cm->y_min[i] > cm->y_max[i] || !isfinite(cm->y_jump[i])
            || !isfinite(cm->y_stuck[i]))
            return 1;
    for (i = 0; i < PA_P; ++i)
        if (!isfinite(lower[i]) || !isfinite(upper[i]) || !(lower[i] < upper[i])
            || !isfinite(cm->theta0[i]) || cm->theta0[i] < lower[i] || cm->theta0[i] > upper[i])
            return 1;
    if (!PA_THETA_PHYSICAL(cm->theta0)) return 1;       /* physical set: theta0 consistent */
    return 0;
}

static int finite_nonneg(const pa_real v[], int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!(v[i] >= 0) || !isfinite(v[i])) return 0;
    return 1;
}

static int finite_positive(const pa_real v[], int n)
{
    int i;
    for (i = 0; i < n; ++i)
        if (!(v[i] > 0) || !isfinite(v[i])) return 0;
    return 1;
}

/* Does the stepped state still explain the accepted measurements (within 2 y_jump)? */
static int consistent(const void *ctx, const pa_ops *ops, const pa_common *cm,
                      const pa_inputs *in, const pa_real znew[], const pa_real y[])
{
    pa_real yhat[PA_N];
    int i;
    ops->predict(ctx, in, znew, yhat);
    for (i = 0; i < PA_N; ++i)
        if (in->accept[i] && cm->y_jump[i] > 0
            && !(y[i] - yhat[i] <= 2 * cm->y_jump[i] && yhat[i] - y[i] <= 2 * cm->y_jump[i]))
            return 0;
    return 1;
}

/* One sample of any controller (the semantics at the top of this file). z is committed in
 * place; *errors counts steps that returned PA_ERR_INPUT or PA_ERR_STATE. */
static int guarded_step(const void *ctx, const pa_ops *ops, const pa_common *cm, pa_real z[],
                        PA_FN(guard) *g, const pa_real y[], const pa_real q_d[],
                        const pa_real qd_d[], const pa_real qdd_d[], pa_real tau[],
                        unsigned long *errors)
{
    pa_inputs in;
    pa_real yuse[PA_N], yhat[PA_N], znew[PA_EKF_NZ], theta_start[PA_P], law[PA_LAW_SIZE];
    int accept[PA_N], unchanged[PA_N];
    int i, rejected = 0, ok, attempt;
    in.y = yuse; in.q_d = q_d; in.qd_d = qd_d; in.qdd_d = qdd_d;
    in.accept = accept; in.frozen = 0;
    in.law_at = 0; in.law = law; in.law_saturated = 0;
    if (!all_finite(q_d, PA_N) || !all_finite(qd_d, PA_N) || !all_finite(qdd_d, PA_N)) {
        hold_torque(cm, g, tau);
        (*errors)++;
        return PA_ERR_INPUT;
    }
    ops->predict(ctx, &in, z, yhat);                            /* 2. measurement gate */
    for (i = 0; i < PA_N; ++i) {
        /* y_i unchanged to the bit (-Wfloat-equal: two comparisons; NaN counts as a change) */
        const int same = isfinite(y[i]) && isfinite(g->y_raw[i]) && !(y[i] < g->y_raw[i])
            && !(y[i] > g->y_raw[i]);
        const pa_real previous = g->y_raw[i];
        int stuck = 0;
        unchanged[i] = same;
        if (same) {
            /* a reference still coming towards the reading from further than y_stuck explains
             * it (a joint waiting for the reference after a large error; for at most
             * reinit_after samples); otherwise the reading is stuck once the reference has
             * moved y_stuck */
            const pa_real dist = magnitude(q_d[i] - y[i]);
            g->same_run[i]++;
            if (dist < magnitude(g->ref_at_change[i] - y[i]) && dist > cm->y_stuck[i]
                && g->same_run[i] <= (unsigned long)cm->reinit_after)
                g->ref_at_change[i] = q_d[i];
            else
                stuck = cm->y_stuck[i] > 0
                    && magnitude(q_d[i] - g->ref_at_change[i]) > cm->y_stuck[i];
        } else {
            g->ref_at_change[i] = q_d[i];
            g->same_run[i] = 0;
        }
        g->y_raw[i] = y[i];
        if (stuck && g->reject_run[i] == 0) {
            /* found stuck while it was being accepted: since the reading froze the observer has
             * fitted a stopped joint; re-anchor the joint where the reference took it */
            yhat[i] = y[i] + (q_d[i] - g->ref_at_change[i]);
            ops->follow_reference(ctx, &in, z, i, yhat[i]);
            g->stuck[i] = 1;
        }
        if (g->stuck[i] || g->lost[i]) {      /* the usual joint has neither: one test */
            /* a reading live again restarts the joint from it, even beyond the jump gate (the
             * arm may have drifted that far while the joint was blind), once it is consistent:
             * finite, in range, within y_jump of the previous sample (one garbage word is not
             * enough). Live again: a stuck reading that moves, or a joint back from a dropout
             * (a non-finite sample since its last accepted one: nothing known of it meanwhile;
             * an offset reading wandering in and out of range is no dropout) beyond the jump
             * gate, after a plausible sample */
            const int consistent = isfinite(y[i]) && in_range(cm, i, y[i])
                && !(cm->y_jump[i] > 0 && !(magnitude(y[i] - previous) <= cm->y_jump[i]));
            const int moved = !same && g->stuck[i];
            const int back = g->lost[i] && cm->y_jump[i] > 0 && in_range(cm, i, previous)
                && !(magnitude(y[i] - yhat[i]) <= cm->y_jump[i]);
            if (consistent && (moved || back)) {
                ops->reinit_joint(ctx, &in, z, i, y[i]);
                yhat[i] = y[i];
                if (moved) g->stuck[i] = 0;
                g->recoveries++;
            }
        }
        if (!isfinite(y[i])) g->lost[i] = 1;
        accept[i] = isfinite(y[i]) && in_range(cm, i, y[i]) && !stuck
            && !(cm->y_jump[i] > 0 && !(y[i] - yhat[i] <= cm->y_jump[i]
                                        && yhat[i] - y[i] <= cm->y_jump[i]));
    }
    if (ops->gate != 0 && !ops->gate(ctx, z, y, yhat, accept))
        for (i = 0; i < PA_N; ++i) accept[i] = 0;
    for (i = 0; i < PA_N; ++i) {
        if (!accept[i]) {
            g->reject_run[i]++;
            if (g->reject_run[i] > (unsigned long)cm->reinit_after && isfinite(y[i])
                && in_range(cm, i, y[i])) {
                ops->reinit_joint(ctx, &in, z, i, y[i]);
                yhat[i] = y[i];
                accept[i] = 1;
                g->recoveries++;
            } else {
                rejected = 1;
            }
        } else if (g->reject_run[i] > 0 && ops->resync) {
            ops->reinit_joint(ctx, &in, z, i, y[i]);   /* back after rejections: re-sync */
            yhat[i] = y[i];
        }
        if (accept[i]) {
            g->reject_run[i] = 0;
            if (!unchanged[i]) g->stuck[i] = 0;      /* a frozen reading taken stays suspect */
            g->lost[i] = 0;
            g->y_last[i] = y[i];
            yuse[i] = y[i];
        } else {
            yuse[i] = yhat[i];
        }
    }
    if (rejected) {
        g->outliers++;
        in.frozen = 1;
    }
    ops->torque(ctx, &in, z, tau);                               /* 3. torque */
    /* the law's torque not applied (or, when held, Lee-Khalil's T^s saturated) */
    if ((saturate(tau, cm->torque_limit) && ops->law_torque)
        || (cm->saturation_hold > 0 && in.law_saturated)) {
        in.frozen = 1;
        g->hold_run = (unsigned long)cm->saturation_hold;
    } else if (g->hold_run > 0) {                                /* settling after a clip */
        in.frozen = 1;
        g->hold_run--;
    }
    ok = all_finite(tau, PA_N);
    if (!ok) hold_torque(cm, g, tau);
    memcpy(theta_start, z + ops->theta_at, sizeof theta_start);
    for (attempt = 0; attempt < 2; ++attempt) {   /* 4. the step; once more, adaptation frozen */
        if (ok && advance(ops, ctx, cm, &in, tau, z, znew) == 0
            && consistent(ctx, ops, cm, &in, znew, y)) {
            ops->update(ctx, znew);
            memcpy(z, znew, sizeof(pa_real) * (size_t)ops->nz);
            if (attempt > 0) return PA_ERR_STATE;
            if (!rejected) memcpy(g->theta_good, theta_start, sizeof theta_start);
            g->fail_run = 0;
            return rejected ? PA_WARN_OUTLIER : PA_OK;                 /* a normal step */
        }
        if (attempt == 0) {
            (*errors)++;
            g->fail_run++;
            in.frozen = 1;
        }
    }
    if (g->fail_run > (unsigned long)cm->reinit_after) memcpy(g->theta_good, cm->theta0,
                                                              sizeof g->theta_good);
    for (i = 0; i < PA_N; ++i)   /* a blind joint: its prediction (y_last is as old as the run) */
        if (accept[i] || !isfinite(yhat[i]) || !in_range(cm, i, yhat[i]))
            yhat[i] = accept[i] ? y[i] : g->y_last[i];
    ops->restart(ctx, &in, z, yhat, g->theta_good);              /* re-initialise */
    g->recoveries++;
    return PA_ERR_STATE;
}
