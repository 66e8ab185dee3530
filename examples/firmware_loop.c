/* firmware_loop.c — a firmware-style 500 Hz control loop linking the generated static library.
 *
 *   firmware_loop [seconds=5] [controller=craig|lk|ekf]
 *
 * Runs one of the paper's controllers, configured by the robot's generated model-based defaults
 * (<robot>_<ctrl>_default_config() of <robot>_defaults.h: gains from its mass matrix, sample
 * time, encoder resolution and torque limits), against the C simulation of the robot's plant
 * (<robot>_plant_step at the true parameters), sampled with absolute-deadline sleeps
 * (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)) at the defaults' sample time. Each
 * sample: sleep until the deadline, read the joint positions quantised at the defaults'
 * encoder resolution, advance the reference (a square wave about the centre of each joint's
 * range, <robot>_default_reference(), period 10 s, through the prefilter of Eq. (4),
 * csrc/pa_prefilter.h), run *_step (timed), then let the simulated plant move over Ts. At the
 * end it prints step-time and wake-up-latency statistics, deadline misses, non-OK statuses and
 * the peak tracking error over the last half of the run. Exit code 0 when every step returned
 * PA_OK or PA_WARN_COVARIANCE and every joint's peak error is below a quarter of its square
 * wave's step (2 x amplitude), else 1 (2: bad arguments, 3: initialisation or clock failure).
 *
 * On real hardware, replace measure() and the plant_step() call by the resolver read-out and the
 * DAC/amplifier write; nothing else changes. No heap: every buffer is static and fixed-size.
 *
 * The robot is chosen at compile time: -DROBOT=carleton -DROBOT_UPPER=CARLETON
 * -DROBOT_HEADER='"carleton_defaults.h"' (examples/CMakeLists.txt passes them).
 */
#define _POSIX_C_SOURCE 200112L

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifndef ROBOT
#define ROBOT carleton
#define ROBOT_UPPER CARLETON
#define ROBOT_HEADER "carleton_defaults.h"
#endif

#include ROBOT_HEADER

#define PASTE_(a, b) a##_##b
#define PASTE(a, b) PASTE_(a, b)
#define FN(x) PASTE(ROBOT, x)          /* FN(craig_step) -> carleton_craig_step */
#define UP(x) PASTE(ROBOT_UPPER, x)    /* UP(N) -> CARLETON_N */
#define STR_(x) #x
#define STR(x) STR_(x)

typedef FN(real) pa_real;
#define PA_R(x) UP(R)(x)
#define PA_EXP(x) UP(EXP)(x)
#include "pa_prefilter.h"

#define NJ UP(N)                       /* joints */
#define NP UP(P)                       /* parameters */
#define TS_NS UP(DEFAULT_TS_NS)        /* the defaults' sample time */
#define MAX_SECONDS 60
#define MAX_SAMPLES (MAX_SECONDS * (1000000000L / TS_NS))
#define SUBSTEPS 4                     /* plant RK4 substeps per sample */

static const pa_real Ts = (pa_real)((double)TS_NS * 1e-9);
static const double PI = 3.14159265358979323846;

/* statistics buffers (static, fixed size) */
static long step_ns[MAX_SAMPLES];
static long wake_ns[MAX_SAMPLES];

typedef enum { CTRL_CRAIG, CTRL_LK, CTRL_EKF } ctrl_kind;

static union {
    FN(craig) craig;
    FN(lk) lk;
    FN(ekf) ekf;
} ctrl;

static long diff_ns(const struct timespec *a, const struct timespec *b)   /* a - b */
{
    return (long)(a->tv_sec - b->tv_sec) * 1000000000L + (a->tv_nsec - b->tv_nsec);
}

static void add_ns(struct timespec *t, long ns)
{
    t->tv_nsec += ns;
    while (t->tv_nsec >= 1000000000L) {
        t->tv_nsec -= 1000000000L;
        t->tv_sec += 1;
    }
}

static int cmp_long(const void *a, const void *b)
{
    const long x = *(const long *)a, y = *(const long *)b;
    return (x > y) - (x < y);
}

/* nearest-rank percentile of a sorted array: the ceil(pct/100 * n)-th smallest */
static long percentile(const long *sorted, long n, int pct)
{
    long rank = (pct * n + 99) / 100;
    if (rank < 1) rank = 1;
    return sorted[rank - 1];
}

/* encoder of the defaults' resolution: y = lsb * rint(q / lsb), lsb = 2 pi / 2^bits */
static void measure(const pa_real q[], pa_real y[])
{
    const pa_real lsb = (pa_real)(2.0 * PI / ldexp(1.0, UP(ENCODER_BITS)));
    int i;
    for (i = 0; i < NJ; ++i) y[i] = lsb * UP(RINT)(q[i] / lsb);
}

/* square wave about `centre` with period 10 s, +amplitude over the first half period */
static pa_real command(long k, pa_real centre, pa_real amplitude)
{
    const long period = 10L * (1000000000L / TS_NS);
    return (k % period) < period / 2 ? centre + amplitude : centre - amplitude;
}

static int configure(ctrl_kind kind)
{
    switch (kind) {
    case CTRL_LK: {
        FN(lk_config) cfg;
        FN(lk_default_config)(&cfg);
        return FN(lk_init)(&ctrl.lk, &cfg);
    }
    case CTRL_CRAIG: {
        FN(craig_config) cfg;
        FN(craig_default_config)(&cfg);
        return FN(craig_init)(&ctrl.craig, &cfg);
    }
    case CTRL_EKF: {
        FN(ekf_config) cfg;
        FN(ekf_default_config)(&cfg);
        return FN(ekf_init)(&ctrl.ekf, &cfg);
    }
    }
    return PA_ERR_CONFIG;
}

static int reset(ctrl_kind kind, const pa_real y0[], const pa_real q_d0[])
{
    switch (kind) {
    case CTRL_LK: return FN(lk_reset)(&ctrl.lk, y0, q_d0);
    case CTRL_CRAIG: return FN(craig_reset)(&ctrl.craig, y0);
    case CTRL_EKF: return FN(ekf_reset)(&ctrl.ekf, y0);
    }
    return PA_ERR_CONFIG;
}

static int step(ctrl_kind kind, const pa_real y[], const pa_real q_d[], const pa_real qd_d[],
                const pa_real qdd_d[], pa_real tau[])
{
    switch (kind) {
    case CTRL_LK: return FN(lk_step)(&ctrl.lk, y, q_d, qd_d, qdd_d, tau);
    case CTRL_CRAIG: return FN(craig_step)(&ctrl.craig, y, q_d, qd_d, qdd_d, tau);
    case CTRL_EKF: return FN(ekf_step)(&ctrl.ekf, y, q_d, qd_d, qdd_d, tau);
    }
    return PA_ERR_CONFIG;
}

int main(int argc, char **argv)
{
    const char *names[] = {"craig", "lk", "ekf"};
    ctrl_kind kind = CTRL_CRAIG;
    double seconds = 5.0;
    long samples, k, misses = 0, not_ok = 0, cov_warnings = 0, other = 0;
    pa_real theta_true[NP], theta0[NP], lower[NP], upper[NP], torque_limit[NJ];
    pa_real q[NJ], qd[NJ], y[NJ], tau[NJ], q_d[NJ], qd_d[NJ], qdd_d[NJ];
    pa_real filt_state[NJ][2], peak[NJ], centre[NJ], amplitude[NJ];
    pa_prefilter filt;
    struct timespec deadline, now, t0, t1;
    int i, status, ok;

    if (argc > 1) {
        char *end;
        seconds = strtod(argv[1], &end);
        if (*end != '\0' || !(seconds > 0) || seconds > MAX_SECONDS) {
            fprintf(stderr, "firmware_loop: seconds must be in (0, %d], got '%s'\n", MAX_SECONDS,
                    argv[1]);
            return 2;
        }
    }
    if (argc > 2) {
        for (i = 0; i < 3 && strcmp(argv[2], names[i]) != 0; ++i) {
        }
        if (i == 3) {
            fprintf(stderr, "firmware_loop: controller must be craig, lk or ekf, got '%s'\n",
                    argv[2]);
            return 2;
        }
        kind = (ctrl_kind)i;
    }
    if (argc > 3) {
        fprintf(stderr, "usage: firmware_loop [seconds=5] [controller=craig|lk|ekf]\n");
        return 2;
    }
    samples = (long)(seconds * (1e9 / (double)TS_NS) + 0.5);
    if (samples < 1) samples = 1;

    FN(spec_parameters)(theta_true, theta0, lower, upper, torque_limit);
    FN(default_reference)(centre, amplitude);
    status = configure(kind);
    if (status != PA_OK) {
        fprintf(stderr, "firmware_loop: %s init failed with status %d\n", names[kind], status);
        return 3;
    }
    if (pa_prefilter_init(&filt, Ts) != 0) {
        fprintf(stderr, "firmware_loop: prefilter init failed\n");
        return 3;
    }
    for (i = 0; i < NJ; ++i) {          /* robot at rest at the centre of its range */
        q[i] = centre[i];
        qd[i] = PA_R(0.0);
        filt_state[i][0] = centre[i];
        filt_state[i][1] = PA_R(0.0);
        q_d[i] = centre[i];
        peak[i] = PA_R(0.0);
    }
    measure(q, y);
    status = reset(kind, y, q_d);       /* first measurement, reference at rest */
    if (status != PA_OK) {
        fprintf(stderr, "firmware_loop: %s reset failed with status %d\n", names[kind], status);
        return 3;
    }

    if (clock_gettime(CLOCK_MONOTONIC, &deadline) != 0) {
        perror("firmware_loop: clock_gettime");
        return 3;
    }
    for (k = 0; k < samples; ++k) {
        int rc;
        add_ns(&deadline, TS_NS);
        do {
            rc = clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &deadline, NULL);
        } while (rc == EINTR);
        if (rc != 0) {
            fprintf(stderr, "firmware_loop: clock_nanosleep: %s\n", strerror(rc));
            return 3;
        }
        clock_gettime(CLOCK_MONOTONIC, &now);
        wake_ns[k] = diff_ns(&now, &deadline);
        if (wake_ns[k] > TS_NS) misses++;

        measure(q, y);
        for (i = 0; i < NJ; ++i) {
            pa_real r[3];
            pa_prefilter_step(&filt, filt_state[i], command(k, centre[i], amplitude[i]), r);
            q_d[i] = r[0];
            qd_d[i] = r[1];
            qdd_d[i] = r[2];
        }

        clock_gettime(CLOCK_MONOTONIC, &t0);
        status = step(kind, y, q_d, qd_d, qdd_d, tau);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        step_ns[k] = diff_ns(&t1, &t0);

        if (status != PA_OK) {
            not_ok++;
            if (status == PA_WARN_COVARIANCE) cov_warnings++;
            else other++;
        }
        if (2 * k >= samples) {         /* last half: peak |q - q_d| at the sample instants */
            for (i = 0; i < NJ; ++i) {
                pa_real e = q[i] - q_d[i];
                if (e < PA_R(0.0)) e = -e;
                if (isnan(e) || e > peak[i]) peak[i] = e;   /* a NaN sticks */
            }
        }

        FN(plant_step)(q, qd, tau, theta_true, Ts / (pa_real)SUBSTEPS, SUBSTEPS);
    }

    qsort(step_ns, (size_t)samples, sizeof step_ns[0], cmp_long);
    qsort(wake_ns, (size_t)samples, sizeof wake_ns[0], cmp_long);
    ok = other == 0;
    printf("firmware_loop: robot %s, controller %s, real %s, Ts %ld ns, %g s\n", STR(ROBOT),
           names[kind], sizeof(pa_real) == sizeof(float) ? "float" : "double", TS_NS, seconds);
    printf("samples: %ld\n", samples);
    printf("step time [ns]: median %ld p99 %ld max %ld\n", percentile(step_ns, samples, 50),
           percentile(step_ns, samples, 99), step_ns[samples - 1]);
    printf("wake-up latency [us]: median %.1f p99 %.1f max %.1f\n",
           (double)percentile(wake_ns, samples, 50) / 1e3,
           (double)percentile(wake_ns, samples, 99) / 1e3, (double)wake_ns[samples - 1] / 1e3);
    printf("deadline misses (latency > Ts): %ld\n", misses);
    printf("non-OK statuses: %ld (PA_WARN_COVARIANCE: %ld, errors: %ld)\n", not_ok, cov_warnings,
           other);
    printf("peak |q - q_d| over the last half [rad]:");
    for (i = 0; i < NJ; ++i) {
        printf(" %.4f", (double)peak[i]);
        if (!(peak[i] < PA_R(0.5) * amplitude[i])) ok = 0;   /* a quarter of the step */
    }
    printf("\n");
    printf("result: %s\n", ok ? "PASS" : "FAIL");
    return ok ? 0 : 1;
}
