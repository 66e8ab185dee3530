/* pa_closed_loop.h — plant and closed-loop simulation (hosted builds: tests, benchmarks, the
 * fault campaign and the firmware example); included by pa_control_impl.h. */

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

/* Closed loop in sampled mode, as pyadapt.sim.simulate: at sample k the position is measured
 * (y = q + noise[k], or quantised to lsb when lsb > 0), a sensor fault is applied (hold[k][i]:
 * the previous sample's y_i repeats; else fault[k][i] is added, so NaN, +-Inf and huge values
 * pass through), the controller steps and the plant is integrated over Ts. ref holds
 * (steps + 1) rows of [q_d, qd_d, qdd_d]; noise, fault, hold (steps x N) may be null. Logs (each
 * may be null) get the state at t_k, the torque applied over [t_k, t_k+1), the controller state
 * before the step (every z_every-th sample only: the EKF's state holds its covariance) and the
 * step's status. Returns the number of samples completed, negated when
 * the plant diverged: its state is not finite or |q - q_d| exceeds `divergence` (also after the
 * last sample). A controller error does not stop the run: its status is logged. The plant runs
 * at theta before sample switch_step and at theta_after from it on (a payload picked up; the
 * controller is not told); theta_after null: theta throughout. */
static long closed_loop(void *c, pa_step_fn step, const pa_real *z, int nz, long steps,
                        int substeps, pa_real Ts, const pa_real theta[],
                        const pa_real theta_after[], long switch_step, const pa_real ref[],
                        const pa_real noise[], pa_real lsb, const pa_real fault[],
                        const unsigned char hold[], const pa_real q0[], pa_real divergence,
                        pa_real log_q[], pa_real log_qd[], pa_real log_tau[], long z_every,
                        pa_real log_z[], int log_status[])
{
    pa_real q[PA_N], qd[PA_N], y[PA_N], yprev[PA_N], tau[PA_N];
    long k;
    int i, status;
    if (z_every < 1) z_every = 1;
    for (i = 0; i < PA_N; ++i) { q[i] = q0[i]; qd[i] = PA_R(0.0); yprev[i] = q0[i]; }
    for (k = 0; k < steps; ++k) {
        const pa_real *r = ref + k * 3 * PA_N, *rn = ref + (k + 1) * 3 * PA_N;
        for (i = 0; i < PA_N; ++i) {
            if (lsb > 0) y[i] = lsb * PA_RINT(q[i] / lsb);
            else y[i] = noise != 0 ? q[i] + noise[k * PA_N + i] : q[i];
            if (hold != 0 && hold[k * PA_N + i]) y[i] = yprev[i];
            else if (fault != 0) y[i] += fault[k * PA_N + i];
            yprev[i] = y[i];
        }
        if (log_z != 0 && k % z_every == 0)
            memcpy(log_z + (k / z_every) * nz, z, (size_t)nz * sizeof(pa_real));
        status = step(c, y, r, r + PA_N, r + 2 * PA_N, tau);
        if (log_status != 0) log_status[k] = status;
        for (i = 0; i < PA_N; ++i) {
            if (log_q != 0) log_q[k * PA_N + i] = q[i];
            if (log_qd != 0) log_qd[k * PA_N + i] = qd[i];
            if (log_tau != 0) log_tau[k * PA_N + i] = tau[i];
        }
        PA_FN(plant_step)(q, qd, tau, theta_after != 0 && k >= switch_step ? theta_after : theta,
                          Ts / (pa_real)substeps, substeps);
        if (!all_finite(q, PA_N) || !all_finite(qd, PA_N)) return -(k + 1);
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
                                const pa_real theta_after[], long switch_step,                   \
                                const pa_real ref[], const pa_real noise[], pa_real lsb,         \
                                const pa_real fault[], const unsigned char hold[],               \
                                const pa_real q0[], pa_real divergence, pa_real log_q[],         \
                                pa_real log_qd[], pa_real log_tau[], long z_every,               \
                                pa_real log_z[], int log_status[])                               \
    {                                                                                            \
        return closed_loop(c, ctrl##_step_any, c->z, NZ, steps, substeps, c->cfg.Ts, theta,      \
                           theta_after, switch_step, ref, noise, lsb, fault, hold, q0,           \
                           divergence, log_q, log_qd, log_tau, z_every, log_z, log_status);      \
    }

PA_DEFINE_SIMULATE(lk, PA_LK_NZ)
PA_DEFINE_SIMULATE(craig, PA_CR_NZ)
PA_DEFINE_SIMULATE(ekf, PA_EKF_NZ)
