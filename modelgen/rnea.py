"""Derivation for serial robots on CasADi SX expression graphs (never expanding a Lagrangian).

Inverse dynamics is the recursive Newton-Euler algorithm (RNEA) in joint frames, written on
scalars that are either Python floats (folded while the graph is built: zeros and ones of the
geometry never reach the graph) or SX nodes:

  forward:  w_i = Rj^T X^T w_p + a qd,  wd_i = Rj^T X^T wd_p + (Rj^T X^T w_p) x a qd + a qdd,
            acc_i = Rj^T X^T (acc_p + wd_p x p + w_p x (w_p x p))      (revolute; prismatic
            adds 2 w_i x a qd + a qdd), acc_0 = -gravity;
  body:     F_i = m acc_i + wd_i x h + w_i x (w_i x h),  N_i = I wd_i + w_i x I w_i + h x acc_i;
  backward: f_i = F_i + R_c f_c,  n_i = N_i + R_c n_c + p_c x R_c f_c,  tau_i = a . n_i (. f_i);
  plus rotor inertia ia qdd, viscous fv qd and Coulomb fc sign(qd) per joint (fc tanh(qd/v_s)
  with the spec's `coulomb_velocity` v_s > 0: a smooth form whose derivative the EKF can use and
  which does not chatter on an observer's velocity estimate).

From it, by automatic differentiation on the graph:
  M(q) = d tau(q, 0, a; g = 0) / da                   (the unit-acceleration columns)
  C(q, qd) = 1/2 dc/dqd,  c(qd) = tau(q, qd, 0; g = 0) without friction: the Christoffel form.
             c(qd) = Gamma(qd, qd) for the symmetric bilinear Gamma(x, y) = C(q, x) y of the
             Christoffel symbols, so dc/dqd = 2 C(q, qd) (Mdot = C + C^T); a third fewer
             operations than 1/2 (Mdot + K - K^T) with K = d(M qd)/dq (5024 -> 3354 on the Panda)
  C(q, qd) v = 1/2 (dc/dqd) v, one forward-mode derivative of the same pass (the Christoffel
             formula 1/2 (d(M v)/dq qd + d(M qd)/dq v - grad_q(qd^T M v)) gives the same numbers;
             this form has 24-45 % fewer operations in the regressor kernels)
  Y(q, qd, v, a) = d/dtheta [M a + C(q, qd) v + G + friction(qd)]     (Slotine-Li regressor)
  Y theta + Y0 and Y^T w = grad_theta(w^T Y theta) straight from that graph (the laws' products,
  without forming the N x P matrix), and RNEA(q, qd, a; theta) = M a + C qd + G + friction
  Y^T w also by virtual power: w^T tau = sum_k (Omega_k . N_k + U_k . F_k) over the bodies' own
  wrenches and the velocities (Omega_k, U_k) the rates w give them (virtual_power), linear in
  each body's parameters, so reverse mode has no backward recursion to run through
  (6-16 % fewer operations for Y^T w alone, 3-11 % for Craig's Y^T M^-1 w on the bundled
  arms; the emitter keeps the cheapest form)
  J = d r / d[q, qd, theta],  r = RNEA(q, qd, a) (the EKF residual of Eq. 19)
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as cs

from .chain import Chain


def coulomb(chain: Chain, qd):
    """sign(qd), or tanh(qd / v_s) where the chain has a Coulomb velocity scale v_s > 0."""
    vs = chain.coulomb_velocity
    return cs.tanh(qd / vs) if vs > 0 else cs.sign(qd)


# --- scalar helpers: floats fold, SX builds the graph -------------------------------------
def _is_num(x):
    return isinstance(x, float)


def add(a, b):
    if _is_num(a) and _is_num(b):
        return a + b
    if _is_num(a) and a == 0.0:
        return b
    if _is_num(b) and b == 0.0:
        return a
    return a + b


def sub(a, b):
    if _is_num(b) and b == 0.0:
        return a
    if _is_num(a) and a == 0.0:
        return neg(b)
    if _is_num(a) and _is_num(b):
        return a - b
    return a - b


def neg(a):
    return -a if not _is_num(a) else (0.0 if a == 0.0 else -a)


def mul(a, b):
    if _is_num(a) and _is_num(b):
        return a * b
    if _is_num(a):
        if a == 0.0:
            return 0.0
        if a == 1.0:
            return b
        if a == -1.0:
            return neg(b)
    if _is_num(b):
        return mul(b, a)
    return a * b


def dot(u, v):
    out = 0.0
    for x, y in zip(u, v):
        out = add(out, mul(x, y))
    return out


def cross(u, v):
    return [sub(mul(u[1], v[2]), mul(u[2], v[1])),
            sub(mul(u[2], v[0]), mul(u[0], v[2])),
            sub(mul(u[0], v[1]), mul(u[1], v[0]))]


def vadd(*vs):
    out = [0.0, 0.0, 0.0]
    for v in vs:
        out = [add(a, b) for a, b in zip(out, v)]
    return out


def scale(s, v):
    return [mul(s, x) for x in v]


def matvec(R, v):
    return [dot(row, v) for row in R]


def matTvec(R, v):
    return [dot([R[0][j], R[1][j], R[2][j]], v) for j in range(3)]


def _joint_rotation(axis, c, s):
    """Rotation by angle (cos c, sin s) about a unit axis; exact for coordinate axes."""
    ax = [float(a) for a in axis]
    for k in range(3):
        if abs(ax[k]) == 1.0 and all(ax[j] == 0.0 for j in range(3) if j != k):
            sg = ax[k]
            i, j = (k + 1) % 3, (k + 2) % 3
            R = [[0.0] * 3 for _ in range(3)]
            R[k][k] = 1.0
            R[i][i], R[j][j] = c, c
            R[i][j], R[j][i] = neg(mul(sg, s)), mul(sg, s)
            return R
    x, y, z = ax
    t = 1.0 - c
    K = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
    KK = [[sum(K[i][m] * K[m][j] for m in range(3)) for j in range(3)] for i in range(3)]
    return [[add(add(1.0 if i == j else 0.0, mul(K[i][j], s)), mul(KK[i][j], t))
             for j in range(3)] for i in range(3)]


def joint_frame_pi(body, pi):
    """A body's 10 parameters in its joint frame from those in its link frame (SX/float)."""
    return [dot(row, pi) for row in body.to_joint] if body.to_joint is not None else list(pi)


def body_inertia(body, pi):
    """(m, h, I_O) of a body in its joint frame from its 10 link-frame parameters (SX/float)."""
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = joint_frame_pi(body, pi)
    return m, [hx, hy, hz], [[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]


def _forward(chain: Chain, q, qd, qdd, params, gravity=True):
    """The RNEA's forward pass: per body its (R, Rj, pp) and its own wrench (F, N) about its
    frame origin, in its joint frame."""
    g = [float(x) for x in chain.gravity] if gravity else [0.0, 0.0, 0.0]
    w, wd, acc = [0.0] * 3, [0.0] * 3, [-x if x != 0.0 else 0.0 for x in g]
    frames, forces = [], []
    for i, body in enumerate(chain.bodies):
        R, p, a = body.R, list(body.p), [float(x) for x in body.axis]
        if body.type == "revolute":
            c, s = cs.cos(q[i]), cs.sin(q[i])
            Rj = _joint_rotation(a, c, s)
            pp = p
            u = matTvec(R, w)
            ud = matTvec(R, wd)
            al = matTvec(R, vadd(acc, cross(wd, pp), cross(w, cross(w, pp))))
            wu = matTvec(Rj, u)
            w_i = vadd(wu, scale(qd[i], a))
            wd_i = vadd(matTvec(Rj, ud), cross(wu, scale(qd[i], a)), scale(qdd[i], a))
            acc_i = matTvec(Rj, al)
        else:
            Rj = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
            pp = vadd(p, scale(q[i], matvec(R, a)))
            w_i = matTvec(R, w)
            wd_i = matTvec(R, wd)
            acc_i = vadd(matTvec(R, vadd(acc, cross(wd, pp), cross(w, cross(w, pp)))),
                         scale(2.0, cross(w_i, scale(qd[i], a))), scale(qdd[i], a))
        m, h, I = body_inertia(body, params[i])
        F = vadd(scale(m, acc_i), cross(wd_i, h), cross(w_i, cross(w_i, h)))
        N = vadd(matvec(I, wd_i), cross(w_i, matvec(I, w_i)), cross(h, acc_i))
        frames.append((R, Rj, pp))
        forces.append((F, N))
        w, wd, acc = w_i, wd_i, acc_i
    return frames, forces


def _joint_extras(chain: Chain, i, qd, qdd, ex, t=0.0):
    """t plus joint i's rotor inertia and friction torque ia qdd + fv qd + fc coulomb(qd)."""
    t = add(t, mul(ex.get("ia", 0.0), qdd[i]))
    t = add(t, mul(ex.get("fv", 0.0), qd[i]))
    if not (_is_num(qd[i]) and qd[i] == 0.0):
        t = add(t, mul(ex.get("fc", 0.0), coulomb(chain, qd[i])))
    return t


def virtual_power(chain: Chain, q, qd, qdd, params, rates, gravity=True, extras=None):
    """rates^T RNEA(q, qd, qdd) without the backward pass: the power of every body's own wrench
    on the velocity the joint rates give it, sum_k (Omega_k . N_k + U_k . F_k), plus the
    joints' extras. Linear in each body's parameters, so its gradient in theta (Y^T rates) has
    no recursion to run back through."""
    frames, forces = _forward(chain, q, qd, qdd, params, gravity)
    extras = extras or [{}] * chain.n
    om, u, total = [0.0] * 3, [0.0] * 3, 0.0
    for i, body in enumerate(chain.bodies):
        (R, Rj, pp), (F, N) = frames[i], forces[i]
        a = [float(x) for x in body.axis]
        u_i = matTvec(R, vadd(u, cross(om, pp)))
        om_i = matTvec(R, om)
        if body.type == "revolute":
            u_i, om_i = matTvec(Rj, u_i), vadd(matTvec(Rj, om_i), scale(rates[i], a))
        else:
            u_i = vadd(u_i, scale(rates[i], a))
        total = add(total, add(dot(om_i, N), dot(u_i, F)))
        total = add(total, mul(rates[i], _joint_extras(chain, i, qd, qdd, extras[i])))
        om, u = om_i, u_i
    return total


def rnea(chain: Chain, q, qd, qdd, params, gravity=True, extras=None):
    """tau = M(q) qdd + c(q, qd) + g(q) (+ rotor, friction) on scalars.

    params: per body a list of 10 standard parameters (float or SX); extras: per body a dict
    with optional ia, fv, fc (float or SX)."""
    n = chain.n
    frames, forces = _forward(chain, q, qd, qdd, params, gravity)
    tau = [0.0] * n
    f_c, n_c = None, None
    for i in range(n - 1, -1, -1):
        F, N = forces[i]
        f_i, n_i = F, N
        if f_c is not None:
            R, Rj, pp = frames[i + 1]
            fr = matvec(R, matvec(Rj, f_c))
            nr = matvec(R, matvec(Rj, n_c))
            f_i = vadd(F, fr)
            n_i = vadd(N, nr, cross(pp, fr))
        body = chain.bodies[i]
        a = [float(x) for x in body.axis]
        t = dot(a, n_i) if body.type == "revolute" else dot(a, f_i)
        tau[i] = _joint_extras(chain, i, qd, qdd, (extras or [{}] * n)[i], t)
        f_c, n_c = f_i, n_i
    return tau


def _sx(values):
    return cs.vertcat(*[cs.SX(v) if _is_num(v) else v for v in values])


@dataclass
class SerialDerivation:
    """The same pieces as `modelgen.derivation.Derivation`, as CasADi SX matrices."""
    spec: object
    q: tuple
    qd: tuple
    v: tuple
    a: tuple
    theta: tuple
    tau: tuple
    M: cs.SX
    C: cs.SX
    G: cs.SX
    Y: cs.SX
    bias: cs.SX           # C qd + G + friction(qd)
    friction: cs.SX       # fv qd + fc sign(qd) or fc tanh(qd / v_s) (zero without friction)
    Y0: cs.SX             # theta-free part: Y theta + Y0 = M a + C v + G + friction (list mode)
    dr_dq: cs.SX
    dr_dqd: cs.SX
    Y_ekf: cs.SX
    inverse_dynamics: cs.SX   # at the true parameters (numbers folded), in (q, qd, a)
    Mdot: cs.SX           # dM/dt along qd (by AD)
    w: tuple              # the weights of Y^T w
    model_torque: cs.SX   # RNEA(q, qd, a; theta) = M a + C qd + G + friction
    regressor_torque: cs.SX      # Y theta + Y0 = M a + C v + G + friction, in (q, qd, v, a, theta)
    regressor_transpose: cs.SX   # Y^T w (P), in (q, qd, v, a, w)
    regressor_transpose_power: cs.SX   # the same by virtual power (virtual_power)
    regressor_rest: cs.SX        # C(q, qd) v + G + friction = regressor_torque - M a
    backend = "casadi"

    @property
    def n(self):
        return len(self.q)

    @property
    def p(self):
        return len(self.theta)

    @property
    def ekf_J(self):
        return cs.horzcat(self.dr_dq, self.dr_dqd, self.Y_ekf)

    def products_torque(self):
        """Y theta + Y0 with its M a as the product with M (products_dynamics returns that M
        anyway, so no RNEA pass of its own)."""
        return cs.mtimes(self.M, _sx(self.a)) + self.regressor_rest

    def model_torque_forms(self):
        """{form: M a + C qd + G + friction at theta}: one RNEA pass, or M a + h."""
        return {"rnea": self.model_torque, "dense": cs.mtimes(self.M, _sx(self.a)) + self.bias}

    def regressor_forms(self):
        """{form: (Y theta + Y0, Y^T w)}: from the regressor's torque graph (Y^T w by reverse
        mode on it, "graph", or by virtual power, "power"), or the products of the dense Y
        ("dense"); the emitter keeps the cheapest."""
        th, w = _sx(self.theta), _sx(self.w)
        return {"graph": (self.regressor_torque, self.regressor_transpose),
                "power": (self.regressor_torque, self.regressor_transpose_power),
                "dense": (cs.mtimes(self.Y, th) + self.Y0, cs.mtimes(self.Y.T, w))}


def _symbols(prefix, names):
    return tuple(cs.SX.sym(f"{prefix}{j}") for j in names)


def derive_serial(spec) -> SerialDerivation:
    """RNEA-based derivation for kinds "serial" and "urdf" (see the module docstring)."""
    chain, pset = spec.chain, spec.parameter_set
    names = spec.joints
    n = len(names)
    q = _symbols("", names)
    # the derivation's own symbols carry a dot, which no spec name may (specs.common.SYMBOL_RE):
    # they cannot collide with a joint or parameter name (the printers key symbols by name)
    qd = _symbols("qd.", names)
    v = _symbols("v.", names)
    a = _symbols("a.", names)
    tau = _symbols("tau.", names)
    w = _symbols("w.", names)
    theta = tuple(cs.SX.sym(p.name) for p in spec.parameters)
    params, extras = pset.link_values(theta)
    qv, qdv, vv, av = _sx(q), _sx(qd), _sx(v), _sx(a)
    zeros = [0.0] * n

    def dyn(qdd, vel=None, grav=True, ex=True):
        return _sx(rnea(chain, q, vel if vel is not None else zeros, qdd, params, gravity=grav,
                        extras=extras if ex else None))

    # M x = RNEA(q, 0, x; no gravity) + ia x: linear in x, so M = d(M x)/dx
    ia_only = [{"ia": e.get("ia", 0.0)} for e in extras]
    Mx = _sx(rnea(chain, q, zeros, list(a), params, gravity=False, extras=ia_only))
    Mfull = cs.jacobian(Mx, av)
    M = cs.SX(n, n)
    for i in range(n):       # exactly symmetric: the upper triangle mirrored
        for j in range(i, n):
            M[i, j] = Mfull[i, j]
            M[j, i] = Mfull[i, j]
    G = dyn(zeros, ex=False)
    friction = _sx([add(mul(e.get("fv", 0.0), qd[i]), mul(e.get("fc", 0.0), coulomb(chain, qd[i])))
                    for i, e in enumerate(extras)])
    Mdot = cs.reshape(cs.jtimes(cs.vec(M), qv, qdv), n, n)
    c = dyn(zeros, vel=list(qd), grav=False, ex=False)
    # dc/dx at x = qd / 2 is 2 Gamma(qd / 2, .) = C(q, qd): the 1/2 costs n products, not n^2
    half = cs.vertcat(*[0.5 * x for x in qd])
    C = cs.substitute(cs.jacobian(c, qdv), qdv, half)
    Cv = 0.5 * cs.jtimes(c, qdv, vv)
    th = _sx(theta)
    rest = Cv + G + friction
    tau_reg = Mx + rest
    Y = cs.jacobian(tau_reg, th)
    # with parameters = [list], the unlisted link quantities are numbers: their share of the
    # torque is Y0 (zero for "standard" and "base", where every slot is in theta or zero)
    Y0 = cs.substitute(tau_reg, th, cs.SX.zeros(th.shape[0]))
    r = dyn(list(a), vel=list(qd))
    bias = cs.substitute(r, av, cs.SX.zeros(n))
    dr_dq = cs.jacobian(r, qv)
    dr_dqd = cs.jacobian(r, qdv)
    Y_ekf = cs.jacobian(r, th)
    true_params, true_extras = pset.link_values([p.true for p in spec.parameters])
    tid = _sx(rnea(chain, q, list(qd), list(a), true_params, gravity=True, extras=true_extras))
    # Y^T w: tau_reg is linear in theta, so the gradient of w^T tau_reg (reverse mode on the graph)
    Yt_w = cs.gradient(cs.dot(_sx(w), tau_reg), th)
    # the same Y^T w from w^T tau_reg by virtual power (M a + G in one pass, C v as above):
    # no backward recursion for the reverse mode to run back through
    power = virtual_power(chain, q, zeros, list(a), params, w, gravity=True, extras=ia_only) \
        + 0.5 * cs.jtimes(virtual_power(chain, q, list(qd), zeros, params, w, gravity=False),
                          qdv, vv) + cs.dot(_sx(w), friction)
    Yt_w_power = cs.gradient(power, th)
    out = dict(M=M, C=C, G=G, Y=Y, Y0=Y0, bias=bias, friction=friction, dr_dq=dr_dq,
               dr_dqd=dr_dqd, Y_ekf=Y_ekf, inverse_dynamics=tid, Mdot=Mdot, model_torque=r,
               regressor_torque=tau_reg, regressor_transpose=Yt_w,
               regressor_transpose_power=Yt_w_power, regressor_rest=rest)
    out = {k: cs.cse(val) for k, val in out.items()}
    return SerialDerivation(spec=spec, q=q, qd=qd, v=v, a=a, theta=theta, tau=tau, w=w, **out)


def standard_regressor_function(chain: Chain, extra_columns):
    """cs.Function (q, qd, qdd) -> W (n x (10 n + extras)) of the standard parameters,
    columns ordered body by body: the 10 standard ones, then the enabled extras."""
    n = chain.n
    q = cs.SX.sym("q", n)
    qd = cs.SX.sym("qd", n)
    qdd = cs.SX.sym("qdd", n)
    syms, params, extras = [], [], []
    for i in range(n):
        pi = [cs.SX.sym(f"p{i}_{k}") for k in range(10)]
        syms += pi
        params.append(pi)
        ex = {}
        for name in extra_columns:
            s = cs.SX.sym(f"e{i}_{name}")
            syms.append(s)
            ex[name] = s
        extras.append(ex)
    tau = _sx(rnea(chain, [q[i] for i in range(n)], [qd[i] for i in range(n)],
                   [qdd[i] for i in range(n)], params, gravity=True, extras=extras))
    W = cs.jacobian(tau, cs.vertcat(*syms))
    return cs.Function("W", [q, qd, qdd], [W])
