/* pa_chain.h — the looped per-link form of a serial robot's model kernels.
 *
 * Hand-written, robot-agnostic; included by a generated <name>_model.c whose kernels take this
 * form (model.json "forms", modelgen/looped.py), after pa_real, PA_COS, PA_SIN, PA_TANH and
 * PA_CHAIN_N (the number of joints) are defined. The straight-line kernels fold the geometry
 * into their expressions; here one loop body serves every link and the geometry is a table,
 * so the code stays a few KB however many links the robot has: fewer instruction-cache misses
 * where the straight-line code of a large robot is tens of KB.
 *
 * The algorithms are those of modelgen/rnea.py in joint frames, on the same quantities:
 *  - kinematics, with every joint frame turned so that its axis is z (modelgen/looped.py):
 *    E_i = R_i Rz(q_i) (parent frame <- joint frame i; R_i for a prismatic joint),
 *    p_i' = p_i (+ q_i R_i z, prismatic);
 *  - a Newton-Euler pass that is bilinear in two velocity sets x, y: the torque
 *    M acc + Gamma(x, y) + G with Gamma(x, x) = C(q, x) x, so Gamma(qd, v) = C(q, qd) v in the
 *    Christoffel form (the symmetric bilinear form of the velocity terms is unique): the
 *    Slotine-Li torque of the regressor, M a + C(q, qd) v + G, in one pass;
 *  - the adaptation product Y^T w by virtual power: w^T tau = sum_k (Omega_k . N_k + U_k . F_k),
 *    with (Omega_k, U_k) the link velocities the joint rates w give and (F_k, N_k) the link's
 *    Newton-Euler force and moment, linear in its ten parameters, so d(w^T tau)/d pi_k is a
 *    per-link product; the generated code maps it back to theta;
 *  - M by the composite-rigid-body algorithm.
 * Link parameters pi_k = [m, h (3), Ixx, Ixy, Iyy, Ixz, Iyz, Izz] in joint frame k and the joint
 * extras [ia, fv, fc] come from the generated <name>_chain_parameters(theta).
 * No heap, no recursion, no VLAs; every loop is bounded by PA_CHAIN_N.
 */
#ifndef PA_CHAIN_H
#define PA_CHAIN_H

#define PA_CHAIN_HALF ((pa_real)0.5)

typedef struct {
    pa_real R[9];      /* fixed rotation parent frame -> joint frame, row-major */
    pa_real p[3];      /* fixed translation, parent coordinates */
    int prismatic;     /* 0 revolute, 1 prismatic; the joint axis is z of its frame */
} pa_chain_body;

/* The geometry at q: E (9 per link) and p' (3 per link); one spare link, never read, so that
 * gcc's bounds analysis of the loops over children (empty for one link) sees no overread. */
typedef struct {
    pa_real E[9 * (PA_CHAIN_N + 1)];
    pa_real pp[3 * (PA_CHAIN_N + 1)];
} pa_chain_frames;

/* Link quantities of one bilinear pass, kept for the products: velocities of x and y, the
 * angular acceleration and the linear acceleration, per link (3 each). */
typedef struct {
    pa_real wx[3 * PA_CHAIN_N], wy[3 * PA_CHAIN_N], wd[3 * PA_CHAIN_N], acc[3 * PA_CHAIN_N];
} pa_chain_motion;

static void pa_chain_cross(const pa_real a[3], const pa_real b[3], pa_real out[3])
{
    const pa_real x = a[1] * b[2] - a[2] * b[1];
    const pa_real y = a[2] * b[0] - a[0] * b[2];
    const pa_real z = a[0] * b[1] - a[1] * b[0];
    out[0] = x; out[1] = y; out[2] = z;
}

/* out = E^T v (joint frame from parent frame) */
static void pa_chain_rotT(const pa_real E[9], const pa_real v[3], pa_real out[3])
{
    const pa_real x = E[0] * v[0] + E[3] * v[1] + E[6] * v[2];
    const pa_real y = E[1] * v[0] + E[4] * v[1] + E[7] * v[2];
    const pa_real z = E[2] * v[0] + E[5] * v[1] + E[8] * v[2];
    out[0] = x; out[1] = y; out[2] = z;
}

/* out = E v (parent frame from joint frame) */
static void pa_chain_rot(const pa_real E[9], const pa_real v[3], pa_real out[3])
{
    const pa_real x = E[0] * v[0] + E[1] * v[1] + E[2] * v[2];
    const pa_real y = E[3] * v[0] + E[4] * v[1] + E[5] * v[2];
    const pa_real z = E[6] * v[0] + E[7] * v[1] + E[8] * v[2];
    out[0] = x; out[1] = y; out[2] = z;
}

static pa_real pa_chain_dot(const pa_real a[3], const pa_real b[3])
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* I v for the symmetric inertia of pi (entries 4..9: Ixx, Ixy, Iyy, Ixz, Iyz, Izz) */
static void pa_chain_inertia(const pa_real pi[10], const pa_real v[3], pa_real out[3])
{
    out[0] = pi[4] * v[0] + pi[5] * v[1] + pi[7] * v[2];
    out[1] = pi[5] * v[0] + pi[6] * v[1] + pi[8] * v[2];
    out[2] = pi[7] * v[0] + pi[8] * v[1] + pi[9] * v[2];
}

/* Coulomb friction's velocity function: tanh(x / vs) for vs > 0, else sign(x) (sign(0) = 0),
 * as modelgen.rnea.coulomb. */
static pa_real pa_chain_coulomb(pa_real x, pa_real vs)
{
    if (vs > 0) return PA_TANH(x / vs);
    return (pa_real)((x > 0) - (x < 0));
}

/* E_i = R_i Rz(q_i) (revolute) or R_i, p'_i = p_i (+ q_i R_i z, prismatic) */
static void pa_chain_kinematics(const pa_chain_body B[], const pa_real q[], pa_chain_frames *fr)
{
    int i, r;
    for (i = 0; i < PA_CHAIN_N; ++i) {
        const pa_real *R = B[i].R, *p = B[i].p;
        pa_real *E = fr->E + 9 * i, *pp = fr->pp + 3 * i;
        if (B[i].prismatic) {
            for (r = 0; r < 9; ++r) E[r] = R[r];
            for (r = 0; r < 3; ++r) pp[r] = p[r] + q[i] * R[3 * r + 2];
        } else {
            const pa_real c = PA_COS(q[i]), s = PA_SIN(q[i]);
            for (r = 0; r < 3; ++r) {
                E[3 * r] = c * R[3 * r] + s * R[3 * r + 1];
                E[3 * r + 1] = c * R[3 * r + 1] - s * R[3 * r];
                E[3 * r + 2] = R[3 * r + 2];
                pp[r] = p[r];
            }
        }
    }
}

/* u = a x (b x c) + b x (a x c), the symmetrised double cross product of a bilinear term
 * (2 a x (a x c) when a = b) */
static void pa_chain_sym_cross(int same, const pa_real a[3], const pa_real b[3],
                               const pa_real c[3], pa_real u[3])
{
    pa_real s[3], t[3];
    int k;
    pa_chain_cross(b, c, s);
    pa_chain_cross(a, s, t);
    if (same) {
        for (k = 0; k < 3; ++k) u[k] = t[k] + t[k];
    } else {
        pa_chain_cross(a, c, s);
        pa_chain_cross(b, s, u);
        for (k = 0; k < 3; ++k) u[k] += t[k];
    }
}

/* The bilinear Newton-Euler pass: tau = M acc_j + Gamma(x, y) + G(g0 = -gravity) without the
 * joint extras (x = y gives the usual RNEA with velocity x). x, y, acc_j may be 0 (zero).
 * Keeps the link motion in *mo when mo is not 0. */
static void pa_chain_pass(const pa_chain_body B[], const pa_chain_frames *fr, const pa_real pi[],
                          const pa_real g0[3], const pa_real x[], const pa_real y[],
                          const pa_real acc_j[], pa_real tau[], pa_chain_motion *mo)
{
    pa_chain_motion local;
    pa_chain_motion *m = mo != 0 ? mo : &local;
    const int same = x == y;   /* one velocity: each symmetrised pair is one term twice */
    pa_real F[3 * PA_CHAIN_N], Nm[3 * PA_CHAIN_N];
    pa_real wx[3] = {0, 0, 0}, wy[3] = {0, 0, 0}, wd[3] = {0, 0, 0}, acc[3];
    pa_real f[3] = {0, 0, 0}, n[3] = {0, 0, 0};
    int i, k;
    for (k = 0; k < 3; ++k) acc[k] = g0[k];
    for (i = 0; i < PA_CHAIN_N; ++i) {
        const pa_real *E = fr->E + 9 * i, *pp = fr->pp + 3 * i, *pk = pi + 10 * i;
        const pa_real xi = x != 0 ? x[i] : 0, yi = y != 0 ? y[i] : 0;
        const pa_real ai = acc_j != 0 ? acc_j[i] : 0;
        pa_real t[3], u[3], c[3], Iw[3], *wxi = m->wx + 3 * i, *wyi = m->wy + 3 * i;
        pa_real *wdi = m->wd + 3 * i, *acci = m->acc + 3 * i;
        /* parent-frame acceleration of this origin: acc + wd x p' + sym(wx x (wy x p')) */
        pa_chain_cross(wd, pp, t);
        pa_chain_sym_cross(same, wx, wy, pp, c);
        for (k = 0; k < 3; ++k) u[k] = acc[k] + t[k] + PA_CHAIN_HALF * c[k];
        pa_chain_rotT(E, u, acci);
        pa_chain_rotT(E, wx, wxi);
        pa_chain_rotT(E, wy, wyi);
        pa_chain_rotT(E, wd, wdi);
        if (B[i].prismatic) {
            /* + sym(2 w x z qd) + z qdd */
            acci[0] += yi * wxi[1] + xi * wyi[1];
            acci[1] -= yi * wxi[0] + xi * wyi[0];
            acci[2] += ai;
        } else {
            /* wd += sym(w_parent x z qd) + z qdd, w += z qd */
            wdi[0] += PA_CHAIN_HALF * (yi * wxi[1] + xi * wyi[1]);
            wdi[1] -= PA_CHAIN_HALF * (yi * wxi[0] + xi * wyi[0]);
            wdi[2] += ai;
            wxi[2] += xi;
            wyi[2] += yi;
        }
        for (k = 0; k < 3; ++k) { wx[k] = wxi[k]; wy[k] = wyi[k]; wd[k] = wdi[k]; acc[k] = acci[k]; }
        /* F = m acc + wd x h + sym(wx x (wy x h)),  N = I wd + sym(wx x I wy) + h x acc */
        pa_chain_cross(wdi, pk + 1, t);
        pa_chain_sym_cross(same, wxi, wyi, pk + 1, c);
        for (k = 0; k < 3; ++k) F[3 * i + k] = pk[0] * acci[k] + t[k] + PA_CHAIN_HALF * c[k];
        pa_chain_inertia(pk, wdi, u);
        pa_chain_inertia(pk, wyi, Iw);
        pa_chain_cross(wxi, Iw, c);
        if (same) {
            for (k = 0; k < 3; ++k) c[k] += c[k];
        } else {
            pa_real c2[3];
            pa_chain_inertia(pk, wxi, Iw);
            pa_chain_cross(wyi, Iw, c2);
            for (k = 0; k < 3; ++k) c[k] += c2[k];
        }
        pa_chain_cross(pk + 1, acci, t);
        for (k = 0; k < 3; ++k) Nm[3 * i + k] = u[k] + PA_CHAIN_HALF * c[k] + t[k];
    }
    for (i = PA_CHAIN_N - 1; i >= 0; --i) {
        /* f_i = F_i + E_c f_c, n_i = N_i + E_c n_c + p'_c x (E_c f_c) (c = i + 1) */
        pa_real fi[3], ni[3];
        for (k = 0; k < 3; ++k) { fi[k] = F[3 * i + k]; ni[k] = Nm[3 * i + k]; }
        if (i + 1 < PA_CHAIN_N) {
            pa_real fc[3], nc[3], mc[3];
            pa_chain_rot(fr->E + 9 * (i + 1), f, fc);
            pa_chain_rot(fr->E + 9 * (i + 1), n, nc);
            pa_chain_cross(fr->pp + 3 * (i + 1), fc, mc);
            for (k = 0; k < 3; ++k) { fi[k] += fc[k]; ni[k] += nc[k] + mc[k]; }
        }
        tau[i] = B[i].prismatic ? fi[2] : ni[2];
        for (k = 0; k < 3; ++k) { f[k] = fi[k]; n[k] = ni[k]; }
    }
}

/* x^T I y as the six coefficients of (Ixx, Ixy, Iyy, Ixz, Iyz, Izz), added with weight s */
static void pa_chain_bilinear(const pa_real x[3], const pa_real y[3], pa_real s, pa_real g[6])
{
    g[0] += s * x[0] * y[0];
    g[1] += s * (x[0] * y[1] + x[1] * y[0]);
    g[2] += s * x[1] * y[1];
    g[3] += s * (x[0] * y[2] + x[2] * y[0]);
    g[4] += s * (x[1] * y[2] + x[2] * y[1]);
    g[5] += s * x[2] * y[2];
}

/* d(w^T tau)/d pi_k (10 per link, into gpi) for the pass that left *mo: the link velocities
 * (Omega, U) of the joint rates w, then per link the derivative of Omega . N + U . F. */
static void pa_chain_products(const pa_chain_body B[], const pa_chain_frames *fr,
                              const pa_chain_motion *mo, const pa_real w[], pa_real gpi[])
{
    pa_real Om[3] = {0, 0, 0}, U[3] = {0, 0, 0};
    int i, k;
    for (i = 0; i < PA_CHAIN_N; ++i) {
        const pa_real *E = fr->E + 9 * i, *pp = fr->pp + 3 * i;
        const pa_real *wx = mo->wx + 3 * i, *wy = mo->wy + 3 * i, *wd = mo->wd + 3 * i;
        const pa_real *acc = mo->acc + 3 * i;
        pa_real t[3], s[3], c[3], *g = gpi + 10 * i;
        /* U_i = E^T (U + Omega x p') (+ z w, prismatic),  Omega_i = E^T Omega (+ z w) */
        pa_chain_cross(Om, pp, t);
        for (k = 0; k < 3; ++k) t[k] += U[k];
        pa_chain_rotT(E, t, U);
        pa_chain_rotT(E, Om, t);
        for (k = 0; k < 3; ++k) Om[k] = t[k];
        if (B[i].prismatic) U[2] += w[i]; else Om[2] += w[i];
        g[0] = pa_chain_dot(U, acc);
        /* h: U x wd + sym((U x wx) x wy) + acc x Omega */
        pa_chain_cross(U, wd, t);
        pa_chain_cross(U, wx, s);
        pa_chain_cross(s, wy, c);
        for (k = 0; k < 3; ++k) g[1 + k] = t[k] + PA_CHAIN_HALF * c[k];
        pa_chain_cross(U, wy, s);
        pa_chain_cross(s, wx, c);
        pa_chain_cross(acc, Om, t);
        for (k = 0; k < 3; ++k) g[1 + k] += PA_CHAIN_HALF * c[k] + t[k];
        /* I: Omega^T I wd + sym((Omega x wx)^T I wy) */
        for (k = 4; k < 10; ++k) g[k] = 0;
        pa_chain_bilinear(Om, wd, 1, g + 4);
        pa_chain_cross(Om, wx, s);
        pa_chain_bilinear(s, wy, PA_CHAIN_HALF, g + 4);
        pa_chain_cross(Om, wy, s);
        pa_chain_bilinear(s, wx, PA_CHAIN_HALF, g + 4);
    }
}

/* M (full, row-major; without the rotor inertia) by the composite-rigid-body algorithm. */
static void pa_chain_mass(const pa_chain_body B[], const pa_chain_frames *fr, const pa_real pi[],
                          pa_real M[])
{
    pa_real c[10 * (PA_CHAIN_N + 1)];   /* (one spare link, as in pa_chain_frames) */
    int i, j, k, r;
    for (k = 0; k < 10 * PA_CHAIN_N; ++k) c[k] = pi[k];
    for (i = PA_CHAIN_N - 1; i > 0; --i) {
        /* add composite i to its parent: h' = E h + m p', I' = E I E^T - m [p']x^2
         * - [p']x [E h]x - [E h]x [p']x */
        const pa_real *E = fr->E + 9 * i, *p = fr->pp + 3 * i, *ci = c + 10 * i;
        pa_real *cp = c + 10 * (i - 1), Eh[3], I[9], EI[9], J[9];
        const pa_real m = ci[0];
        pa_chain_rot(E, ci + 1, Eh);
        I[0] = ci[4]; I[1] = ci[5]; I[2] = ci[7];
        I[3] = ci[5]; I[4] = ci[6]; I[5] = ci[8];
        I[6] = ci[7]; I[7] = ci[8]; I[8] = ci[9];
        for (r = 0; r < 3; ++r)
            for (k = 0; k < 3; ++k)
                EI[3 * r + k] = E[3 * r] * I[k] + E[3 * r + 1] * I[3 + k] + E[3 * r + 2] * I[6 + k];
        for (r = 0; r < 3; ++r)
            for (k = r; k < 3; ++k)
                J[3 * r + k] = EI[3 * r] * E[3 * k] + EI[3 * r + 1] * E[3 * k + 1]
                               + EI[3 * r + 2] * E[3 * k + 2];
        /* -[a]x [b]x - [b]x [a]x = 2 (a.b) 1 - a b^T - b a^T with a = p', b = E h + m p' / 2 */
        {
            const pa_real b0 = Eh[0] + PA_CHAIN_HALF * m * p[0];
            const pa_real b1 = Eh[1] + PA_CHAIN_HALF * m * p[1];
            const pa_real b2 = Eh[2] + PA_CHAIN_HALF * m * p[2];
            const pa_real ab = p[0] * b0 + p[1] * b1 + p[2] * b2;
            cp[4] += J[0] + 2 * ab - 2 * p[0] * b0;
            cp[5] += J[1] - p[0] * b1 - p[1] * b0;
            cp[6] += J[4] + 2 * ab - 2 * p[1] * b1;
            cp[7] += J[2] - p[0] * b2 - p[2] * b0;
            cp[8] += J[5] - p[1] * b2 - p[2] * b1;
            cp[9] += J[8] + 2 * ab - 2 * p[2] * b2;
        }
        cp[0] += m;
        for (k = 0; k < 3; ++k) cp[1 + k] += Eh[k] + m * p[k];
    }
    for (i = 0; i < PA_CHAIN_N; ++i) {
        /* the composite's momentum at unit rate of joint i, (L, K) about origin i, carried
         * down the chain: M_ij = K_z (revolute j) or L_z (prismatic j) */
        const pa_real *ci = c + 10 * i;
        pa_real L[3], K[3];
        if (B[i].prismatic) {           /* L = m z, K = h x z */
            L[0] = 0; L[1] = 0; L[2] = ci[0];
            K[0] = ci[2]; K[1] = -ci[1]; K[2] = 0;
        } else {                        /* L = z x h, K = I z */
            L[0] = -ci[2]; L[1] = ci[1]; L[2] = 0;
            K[0] = ci[7]; K[1] = ci[8]; K[2] = ci[9];
        }
        M[i * PA_CHAIN_N + i] = B[i].prismatic ? L[2] : K[2];
        for (j = i - 1; j >= 0; --j) {
            pa_real L2[3], K2[3], mc[3];
            pa_chain_rot(fr->E + 9 * (j + 1), L, L2);
            pa_chain_rot(fr->E + 9 * (j + 1), K, K2);
            pa_chain_cross(fr->pp + 3 * (j + 1), L2, mc);
            for (k = 0; k < 3; ++k) { L[k] = L2[k]; K[k] = K2[k] + mc[k]; }
            M[i * PA_CHAIN_N + j] = B[j].prismatic ? L[2] : K[2];
            M[j * PA_CHAIN_N + i] = M[i * PA_CHAIN_N + j];
        }
    }
}

#endif /* PA_CHAIN_H */
