/* pa_bench_impl.h — step-time measurement harness (hosted POSIX builds only, never firmware).
 *
 * Included after the robot's <name>_control.h with pa_real and PA_FN(x) defined (as in
 * pa_control_impl.h). Each function replays recorded inputs (measured positions y and reference
 * rows [q_d, qd_d, qdd_d] per sample, e.g. from a closed-loop run of the same controller, so the
 * controller follows that run's trajectory) and times every step call individually with
 * CLOCK_MONOTONIC. pa_timer_overhead_ns measures the cost of the timing itself.
 */
#include <time.h>

static long long pa_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

/* Median-free raw samples: ns[k] = duration of an empty timed region. */
void pa_timer_overhead_ns(long n, long long ns[])
{
    long k;
    for (k = 0; k < n; ++k) {
        const long long t0 = pa_now_ns();
        ns[k] = pa_now_ns() - t0;
    }
}

#define PA_DEFINE_BENCH(ctrl)                                                                   \
    long PA_FN(ctrl##_bench)(PA_FN(ctrl) *c, long steps, const pa_real y[], const pa_real ref[],\
                             long long ns[])                                                    \
    {                                                                                           \
        pa_real tau[PA_N];                                                                      \
        long k;                                                                                 \
        for (k = 0; k < steps; ++k) {                                                           \
            const pa_real *r = ref + k * 3 * PA_N;                                              \
            const long long t0 = pa_now_ns();                                                   \
            const int status = PA_FN(ctrl##_step)(c, y + k * PA_N, r, r + PA_N, r + 2 * PA_N,   \
                                                   tau);                                        \
            ns[k] = pa_now_ns() - t0;                                                           \
            if (status != PA_OK && status != PA_WARN_COVARIANCE) return k;                      \
        }                                                                                       \
        return steps;                                                                           \
    }

PA_DEFINE_BENCH(lk)
PA_DEFINE_BENCH(craig)
PA_DEFINE_BENCH(ekf)

/* Inverse dynamics timed in C: `calls` calls over `count` recorded (q, qd, qdd) rows (cycled);
 * returns the total ns. checksum accumulates tau so the calls cannot be optimised away. */
long long PA_FN(inverse_dynamics_bench)(long calls, long count, const pa_real q[],
                                        const pa_real qd[], const pa_real qdd[],
                                        pa_real *checksum)
{
    pa_real tau[PA_N], acc = 0;
    long k;
    long long t0;
    t0 = pa_now_ns();
    for (k = 0; k < calls; ++k) {
        const long r = (k % count) * PA_N;
        PA_FN(inverse_dynamics)(q + r, qd + r, qdd + r, tau);
        acc += tau[0];
    }
    t0 = pa_now_ns() - t0;
    *checksum = acc;
    return t0;
}

/* Same arguments as the inverse dynamics kernel, no work: the cost of a call from Python. */
void PA_FN(noop_kernel)(const pa_real q[], const pa_real qd[], const pa_real qdd[], pa_real tau[])
{
    (void)q; (void)qd; (void)qdd; (void)tau;
}
