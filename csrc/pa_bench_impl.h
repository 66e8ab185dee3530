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
