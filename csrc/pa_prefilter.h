/* pa_prefilter.h — the reference prefilter of the paper's Eq. (4), exactly discretised.
 *
 * Hand-written, robot-agnostic, header-only. Include it after defining
 *   typedef ... pa_real;        (double or float)
 *   #define PA_R(x) ...         literal of pa_real (x or x##f), e.g. #define PA_R(x) NAME_R(x)
 *   #define PA_EXP(x) ...       (exp or expf)
 * All functions are static, allocation-free, non-recursive, with bounded loops.
 *
 * Filter (one per joint): G(s) = 4 / (s^2 + 4 s + 4), a double pole at s = -2. With the state
 * x = (y, ydot) and the command u:
 *   xdot = A x + B u,   A = [[0, 1], [-4, -4]],   B = [0, 4]^T,   yddot = 4 (u - y) - 4 ydot.
 * Zero-order hold (u constant over each sample of length h), exact:
 *   x_{k+1} = Phi x_k + Gamma u_k,   Phi = e^{A h},   Gamma = int_0^h e^{A s} B ds.
 * For the double pole, e^{A t} = e^{-2t} [[1 + 2t, t], [-4t, 1 - 2t]], hence
 *   Phi   = e^{-2h} [[1 + 2h, h], [-4h, 1 - 2h]]
 *   Gamma = [1 - (1 + 2h) e^{-2h},  4 h e^{-2h}]^T
 * (Gamma is the filter's unit-step response at t = h: y(t) = 1 - (1 + 2t) e^{-2t},
 * ydot(t) = 4 t e^{-2t}.) For small h, 1 - (1 + 2h) e^{-2h} loses almost every digit to
 * cancellation (it is about 2 h^2), so it is evaluated as e^{-x} x^2 phi2(x) with x = 2h and
 * phi2(x) = (e^x - 1 - x) / x^2 = sum_{k>=0} x^k / (k+2)!, a series of positive terms summed by
 * Horner's rule for x <= 1 (truncation below 1e-17 relative); for x > 1 the direct formula is
 * accurate.
 *
 * The step evaluates x_{k+1} = Phi x_k + Gamma u_k in increment form, which is the same map:
 * with g0 = Gamma[0], g1 = Gamma[1] = 4h e^{-2h}, Phi - I = [[-g0, g1/4], [-g1, -(g0 + g1)]], so
 *   y_{k+1}    = y_k    + g0 (u_k - y_k) + (g1 / 4) ydot_k
 *   ydot_{k+1} = ydot_k + g1 (u_k - y_k) - (g0 + g1) ydot_k.
 * Phi's diagonal is 1 - O(h), and rounding it would perturb the state by about eps / h (1e-4 in
 * float at h = 1 ms); the increments keep the error at a few ulp of the output.
 */
#ifndef PA_PREFILTER_H
#define PA_PREFILTER_H

#include <math.h>

typedef struct {
    pa_real phi[4];   /* Phi = e^{A h}, row-major */
    pa_real gam[2];   /* Gamma = int_0^h e^{A s} B ds */
} pa_prefilter;

/* Discretise for the sample time h >= 0 (h = 0 gives Phi = I, Gamma = 0). Returns 0, or -1 when
 * h is negative or not finite: the filter is then set to hold its state (Phi = I, Gamma = 0). */
static int pa_prefilter_init(pa_prefilter *f, pa_real h)
{
    pa_real x, ex, g0;
    int j;
    if (!(h >= PA_R(0.0)) || !isfinite(h)) {
        f->phi[0] = PA_R(1.0); f->phi[1] = PA_R(0.0);
        f->phi[2] = PA_R(0.0); f->phi[3] = PA_R(1.0);
        f->gam[0] = PA_R(0.0); f->gam[1] = PA_R(0.0);
        return -1;
    }
    x = PA_R(2.0) * h;
    ex = PA_EXP(-x);                                 /* e^{-2h} */
    if (x <= PA_R(1.0)) {
        pa_real s = PA_R(1.0);                       /* phi2(x) = (1/2)(1 + x/3 (1 + x/4 (...))) */
        for (j = 20; j >= 3; --j) {
            s = PA_R(1.0) + x * s / (pa_real)j;
        }
        g0 = ex * x * x * (PA_R(0.5) * s);
    } else {
        g0 = PA_R(1.0) - (PA_R(1.0) + x) * ex;
    }
    f->phi[0] = (PA_R(1.0) + x) * ex;                /* (1 + 2h) e^{-2h} */
    f->phi[1] = h * ex;                              /* h e^{-2h} */
    f->phi[2] = PA_R(-4.0) * h * ex;                 /* -4h e^{-2h} */
    f->phi[3] = (PA_R(1.0) - x) * ex;                /* (1 - 2h) e^{-2h} */
    f->gam[0] = g0;                                  /* 1 - (1 + 2h) e^{-2h} */
    f->gam[1] = PA_R(4.0) * h * ex;                  /* 4h e^{-2h} */
    return 0;
}

/* One Eq. (4) sample of one joint. state = (y, ydot) at the current sample; u = the command held
 * until the next one. Writes out = (y, ydot, yddot) at the current sample, BEFORE the update, with
 * yddot = 4 (u - y) - 4 ydot (the acceleration just after u was applied), then advances
 * state <- Phi state + Gamma u. Returns 0, or -1 when u is not finite: u is then replaced by the
 * current output y (the filter brakes towards where it is), so the state stays finite. */
static int pa_prefilter_step(const pa_prefilter *f, pa_real state[2], pa_real u, pa_real out[3])
{
    const pa_real y = state[0], yd = state[1];
    int status = 0;
    if (!isfinite(u)) {
        u = y;
        status = -1;
    }
    out[0] = y;
    out[1] = yd;
    out[2] = PA_R(4.0) * (u - y) - PA_R(4.0) * yd;
    state[0] = y + f->gam[0] * (u - y) + f->phi[1] * yd;            /* Phi x + Gamma u, */
    state[1] = yd + f->gam[1] * (u - y) - (f->gam[0] + f->gam[1]) * yd;  /* increment form */
    return status;
}

#endif /* PA_PREFILTER_H */
