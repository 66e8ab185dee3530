"""Reject serial and URDF robots whose mass matrix is singular at the true parameters.

Links without <inertial> are read as massless (as Pinocchio and KDL do); that is harmless
unless some joint then moves nothing with mass or inertia, which makes M singular and every
controller's M^-1 meaningless. M is evaluated at the true parameters at seeded random
positions; a smallest eigenvalue below a relative 1e-10 fails, naming the joint that carries
most of the null direction.
"""
from __future__ import annotations

import numpy as np

from .errors import SpecError

SAMPLES = 8
REL_TOL = 1e-10


def null_joint(spec, M):
    """(key, joint) to blame for an M that is not positive definite: the joint carrying most
    of the eigenvector of the smallest eigenvalue (serial: its link, urdf: the URDF file)."""
    j = int(np.argmax(np.abs(np.linalg.eigh(0.5 * (M + M.T))[1][:, 0])))
    return (f"model.links[{j}]" if spec.kind == "serial" else "model.file"), spec.joints[j]


def check_regular(spec, deriv, samples=SAMPLES, seed=0):
    if spec.kind not in ("serial", "urdf"):
        return
    import casadi as cs

    fn = cs.Function("M", [cs.vertcat(*deriv.q, *deriv.theta)], [cs.densify(deriv.M)])
    theta = [p.true for p in spec.parameters]
    rng = np.random.default_rng(seed)
    for _ in range(samples):
        q = rng.uniform(-np.pi, np.pi, deriv.n)
        M = np.array(fn(np.concatenate([q, theta]))).reshape(deriv.n, deriv.n)
        w = np.linalg.eigh(0.5 * (M + M.T))[0]
        if not np.all(np.isfinite(w)) or w[0] <= REL_TOL * max(1.0, abs(w[-1])):
            key, joint = null_joint(spec, M)
            raise SpecError(spec.path, key, f"the mass matrix is singular at the true "
                            f"parameters (smallest eigenvalue {w[0]:.3g}): joint "
                            f"{joint!r} moves no mass or inertia (links without "
                            "<inertial> count as massless); give its links inertia or lock "
                            "the joint")
