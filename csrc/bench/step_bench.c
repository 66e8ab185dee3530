/* step_bench.c — times one generated controller step in a C loop, for
 * `pyadapt bench --baseline REV` (pyadapt/studies/baseline.py), which builds it against this
 * checkout's generated library and against an earlier commit's, and runs the two alternately.
 *
 * Built per robot and controller with
 *   -DCONTROL_HEADER='"<name>_control.h"' -DDEFAULTS_HEADER='"<name>_defaults.h"'
 *   -DROBOT_PREFIX=<name> -DSTEP_PREFIX=<name>_<lk|craig|ekf> [-DRESET_WITH_REFERENCE (lk)]
 *   [-DSTEP_INTEGRATOR=PA_INTEGRATOR_DISCRETE (the config's integrator; default its own, RK4)]
 * and linked with lib<name>_pyadapt.a. Usage: step_bench STEPS. The controller starts from
 * <name>_<ctrl>_default_config() at the default reference's centre; the reference is a sine
 * per joint about that centre (a fifth of the default amplitude, 0.5 + 0.1 i rad/s), the
 * measurement 1e-4 rad off it, both computed before the clock starts. Prints the wall time per
 * step in microseconds, the OR of the statuses and a checksum of the torques (equal torques:
 * equal semantics). */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include CONTROL_HEADER
#include DEFAULTS_HEADER

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define STEP(suffix) CAT(STEP_PREFIX, suffix)
#define MAXJ 64

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

int main(int argc, char **argv)
{
    STEP(_config) cfg;
    static STEP() c;
    double centre[MAXJ], amplitude[MAXJ], tau[MAXJ], *ref, sum = 0.0, t0, elapsed;
    long steps, k;
    int i, n, status = 0;
    if (argc != 2 || (steps = atol(argv[1])) < 1) {
        fprintf(stderr, "usage: step_bench STEPS\n");
        return 2;
    }
    n = (int)(sizeof cfg.kp / sizeof cfg.kp[0]);
    if (n > MAXJ) return 2;
    STEP(_default_config)(&cfg);
#ifdef STEP_INTEGRATOR
    cfg.integrator = STEP_INTEGRATOR;
#endif
    CAT(ROBOT_PREFIX, _default_reference)(centre, amplitude);
    ref = malloc(sizeof(double) * 4 * (size_t)n * (size_t)steps);  /* q_d, qd_d, qdd_d, y */
    if (ref == 0 || STEP(_init)(&c, &cfg) != 0) return 1;
    for (k = 0; k < steps; ++k) {
        double *r = ref + 4 * n * k;
        const double t = (double)k * cfg.Ts;
        for (i = 0; i < n; ++i) {
            const double w = 0.5 + 0.1 * i, a = 0.2 * amplitude[i];
            r[i] = centre[i] + a * sin(w * t);
            r[n + i] = a * w * cos(w * t);
            r[2 * n + i] = -a * w * w * sin(w * t);
            r[3 * n + i] = r[i] + 1e-4;
        }
    }
#ifdef RESET_WITH_REFERENCE
    STEP(_reset)(&c, ref + 3 * n, ref);
#else
    STEP(_reset)(&c, ref + 3 * n);
#endif
    t0 = now();
    for (k = 0; k < steps; ++k) {
        const double *r = ref + 4 * n * k;
        status |= STEP(_step)(&c, r + 3 * n, r, r + n, r + 2 * n, tau);
        sum += tau[0];
    }
    elapsed = now() - t0;
    printf("%.6f %d %.12g\n", elapsed / (double)steps * 1e6, status, sum);
    free(ref);
    return 0;
}
