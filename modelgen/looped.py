"""The looped per-link form of a serial robot's kernels (csrc/pa_chain.h).

The straight-line kernels fold every number of the geometry into their expressions: the fewest
operations, but the code grows with the robot (the Panda's `products_dynamics` is about 52 KB
of machine code at -O3), and past the instruction cache the time per call no longer follows
the operation count. The looped form runs one loop body per link over a table of the chain's
geometry (`<name>_chain`), with the link parameters from a small generated map
(`<name>_chain_parameters`, theta -> the ten parameters of each link in its joint frame and the
joint extras) and its transpose for Y^T w. More operations, a few KB of code.

Which form a kernel takes is decided per kernel by `choose` from its straight-line operation
count: the threshold is where the looped form measured faster (`pyadapt bench --forms`; README
"Looped per-link form"). model.json's "forms" records the choice. Only serial robots (kinds
"serial" and "urdf") have a chain, so only they can take the looped form.
"""
from __future__ import annotations

import casadi as cs
import numpy as np

from .rnea import dot, joint_frame_pi

# kernels that have a looped form (csrc/pa_chain.h) and the straight-line operation count above
# which they take it, measured with `pyadapt bench --forms` (README "Looped per-link form"): the
# Lee-Khalil step with so101's 3365 and the Panda's 4132 runs faster straight-line (the Panda's
# 1.7x); the 8-joint test arm (tests/fixtures/chain8.toml) was 1.2x faster looped at 5683 and
# ties at 5327 (Y^T w by virtual power, M a from M), where the smaller looped code is kept.
# Craig's regressor_transpose_minv and the model torque were measured looped and lost on
# every bundled robot (Panda's Craig step 36 % slower), so they have no looped form.
LOOPED_ABOVE_OPS = {"products_dynamics": 5000}
LOOPED = tuple(LOOPED_ABOVE_OPS)


def has_chain(deriv) -> bool:
    return getattr(deriv.spec, "chain", None) is not None and deriv.backend == "casadi"


def choose(kernel: str, straight_ops: int, override=None) -> bool:
    """Whether `kernel` (of a serial robot) takes the looped form: `override` (kernel ->
    bool, for tests and benchmarks) or the measured threshold."""
    unknown = set(override or ()) - set(LOOPED)
    if unknown:
        raise ValueError(f"no looped form for {sorted(unknown)} (there is one for {LOOPED})")
    if override is not None and kernel in override:
        return bool(override[kernel])
    return straight_ops > LOOPED_ABOVE_OPS[kernel]


def literal(NAME, x: float) -> str:
    return f"{NAME}_R({float(x)!r})"


def axis_frame(axis) -> np.ndarray:
    """A rotation Q with Q z = axis: the joint's frame turned so that its axis is z (exact,
    a signed permutation, for coordinate axes)."""
    a = np.asarray(axis, dtype=float)
    ref = np.array([0.0, 1.0, 0.0]) if abs(a[2]) >= 0.9 else np.array([0.0, 0.0, 1.0])
    u = np.cross(ref, a)
    u = u / np.linalg.norm(u)
    return np.column_stack([u, np.cross(a, u), a])


def canonical_frames(chain) -> list:
    """Per body (R', p', Q): the joint frames turned by Q_i so that every axis is z, with
    R'_i = Q_(i-1)^T R_i Q_i and p'_i = Q_(i-1)^T p_i (the base frame is kept)."""
    out, Qp = [], np.eye(3)
    for b in chain.bodies:
        Q = axis_frame(b.axis)
        out.append((Qp.T @ np.asarray(b.R, dtype=float) @ Q,
                    Qp.T @ np.asarray(b.p, dtype=float), Q))
        Qp = Q
    return out


def chain_table(name: str, NAME: str, chain) -> list:
    """The chain's geometry as C: `<name>_chain[N]` and the base acceleration -gravity."""
    rows = []
    for b, (R, p, _) in zip(chain.bodies, canonical_frames(chain)):
        Rt = ", ".join(literal(NAME, R[i, j]) for i in range(3) for j in range(3))
        pt = ", ".join(literal(NAME, x) for x in p)
        rows.append(f"    {{{{{Rt}}},\n     {{{pt}}}, {int(b.type == 'prismatic')}}},"
                    f"   /* {b.joint} */")
    g0 = ", ".join(literal(NAME, -float(x) if float(x) != 0.0 else 0.0) for x in chain.gravity)
    return ([f"#define PA_CHAIN_N {NAME}_N",
             f"#define PA_COS(x) {NAME}_COS(x)",
             f"#define PA_SIN(x) {NAME}_SIN(x)",
             f"#define PA_TANH(x) {NAME}_TANH(x)",
             '#include "pa_chain.h"   /* the looped per-link algorithms */',
             "",
             "/* the chain, each joint frame turned so that its axis is z: fixed rotation and",
             " * translation from the parent frame, joint type */",
             f"static const pa_chain_body {name}_chain[{NAME}_N] = {{"]
            + rows + ["};",
                      "/* base acceleration: -gravity */",
                      f"static const pa_real {name}_chain_g0[3] = {{{g0}}};"])


def _turned(pi, Q):
    """The ten parameters in the frame turned by Q (h' = Q^T h, I' = Q^T I Q), SX/float."""
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = pi
    h = [hx, hy, hz]
    II = [[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]
    Qt = [[float(Q[j, i]) for j in range(3)] for i in range(3)]    # Q^T
    h2 = [dot(Qt[i], h) for i in range(3)]
    QtI = [[dot(Qt[i], [II[k][j] for k in range(3)]) for j in range(3)] for i in range(3)]
    I2 = [[dot(QtI[i], [float(Q[k, j]) for k in range(3)]) for j in range(3)] for i in range(3)]
    return [m, *h2, I2[0][0], I2[0][1], I2[1][1], I2[0][2], I2[1][2], I2[2][2]]


def link_parameter_exprs(deriv):
    """(pi, ex) as SX lists in theta: per link the ten parameters in its turned joint frame
    (10 N) and the extras ia, fv, fc (3 N)."""
    spec = deriv.spec
    params, extras = spec.parameter_set.link_values(deriv.theta)
    pi, ex = [], []
    for body, p, e, (_, _, Q) in zip(spec.chain.bodies, params, extras,
                                     canonical_frames(spec.chain)):
        pi += _turned(joint_frame_pi(body, p), Q)
        ex += [e.get("ia", 0.0), e.get("fv", 0.0), e.get("fc", 0.0)]
    pi, ex = [cs.SX(x) for x in pi], [cs.SX(x) for x in ex]
    # the transpose map (Y^T w back to theta) is the gradient of a map linear in theta
    jac = cs.jacobian(cs.vertcat(*pi, *ex), cs.vertcat(*deriv.theta))
    assert not cs.depends_on(jac, cs.vertcat(*deriv.theta)), "theta -> link map not linear"
    return pi, ex


def coulomb_scale(deriv) -> float:
    return float(deriv.spec.chain.coulomb_velocity)


# Flops of the loops of csrc/pa_chain.h, counted from their code (cross product 9, rotation 15,
# dot 5, inertia times vector 15; a math function counts as one, as in the printers).
def _kinematics_ops(chain):
    return sum(6 if b.type == "prismatic" else 20 for b in chain.bodies)


def _pass_ops(chain, same: bool):
    """One Newton-Euler pass; `same`: one velocity set (x = y), each symmetrised pair once."""
    n = chain.n
    forward = sum((126 if b.type == "prismatic" else 130) - (18 if same else 0)
                  for b in chain.bodies)
    return forward + (102 if same else 144) * n + 48 * (n - 1)


def _mass_ops(chain):
    n = chain.n
    return 147 * (n - 1) + n + 42 * n * (n - 1) // 2


def loop_ops(kernel: str, chain) -> int:
    """Flops of a looped kernel's loops (without the generated parameter maps)."""
    n = chain.n
    if kernel == "products_dynamics":   # two passes, Y^T w (207 per link), M, the joint extras
        return (_kinematics_ops(chain) + _pass_ops(chain, False) + _pass_ops(chain, True)
                + 207 * n + _mass_ops(chain) + 18 * n)
    raise KeyError(kernel)
