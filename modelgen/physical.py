"""Physically consistent link parameters (`[model] parameters = "physical"`).

The estimated vector is every body's 10 standard parameters pi = (m, mx, my, mz, ixx, ixy, iyy,
ixz, iyz, izz) (about the body frame origin, modelgen.chain) plus the spec's extras. A body is
physical when its 4x4 pseudo-inertia

    J = [[Sigma, h], [h^T, m]],   Sigma = tr(I)/2 * 1 - I,   h = (mx, my, mz)

is positive definite (Wensing, Kim & Slotine 2018: J > 0 <=> a positive mass distribution with
these moments; it implies m > 0, principal moments > 0 and the triangle inequalities). If every
body's J is positive definite the spatial inertias are, so M(q, theta) is positive definite at
every q (kinetic energy 0 only when every body, hence every joint, is at rest).

After every step the controllers project theta onto

    J_i >= eps_i * 1 (eigenvalues),  m_i >= mass_min_i,  rotor inertia and friction >= 0

by clipping J's eigenvalues at eps_i (the nearest matrix in the Frobenius norm of J), then raising
J[3, 3] to mass_min_i if needed (adding a positive semidefinite term), then clipping the extras at
0. A body whose J - eps_i/2 * 1 is already positive definite and whose mass is at least mass_min_i
is left untouched bit for bit (the hysteresis keeps a projected body from being projected again
by rounding). The margins come from the spec's own (true) link data, so the true parameters are
always strictly feasible: eps_i = MARGIN * lambda_min(J_true_i), mass_min_i = MARGIN * m_true_i,
except that eps_i is at least EPS_FLOOR * the largest true eigenvalue of any body (a massless
body, a point mass or a thin rod has lambda_min = 0; the floor keeps M strictly positive definite
and moves such a body by a negligible 1e-9 relative amount).

This module holds the layout (used by the C glue and the Python controllers) and the Python
reference projection; csrc/pa_physical.h is the C one (a cyclic Jacobi eigen-decomposition with a
fixed sweep count: bounded, no heap), operation for operation the same; the tests check both
against Pinocchio's pseudo-inertia and numpy's eigh.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MARGIN = 0.1       # fraction of the true body's smallest pseudo-inertia eigenvalue and mass
EPS_FLOOR = 1e-9   # relative floor of eps_i (degenerate true bodies)
JACOBI_SWEEPS = 8  # cyclic Jacobi sweeps of a 4x4 symmetric matrix (quadratic convergence)


@dataclass(frozen=True)
class PhysicalLayout:
    at: tuple          # per body: index of its m in theta (10 standard parameters from there)
    eps: tuple         # per body: smallest eigenvalue kept in J
    mass_min: tuple    # per body: mass floor
    nonneg: tuple      # theta indices of the extras (rotor inertia, friction): >= 0

    def to_json(self) -> dict:
        return {"method": "pseudo-inertia eigenvalue projection after every step",
                "margin": MARGIN, "at": list(self.at), "eps": list(self.eps),
                "mass_min": list(self.mass_min), "nonneg": list(self.nonneg)}


def pseudo_inertia(pi) -> np.ndarray:
    """The 4x4 pseudo-inertia J of one body's standard parameters, or of a stack of them
    (shape (..., 10) -> (..., 4, 4)); the same operations as phys_pseudo in csrc/pa_physical.h."""
    pi = np.asarray(pi, float)
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = np.moveaxis(pi, -1, 0)
    half_tr = 0.5 * (ixx + iyy + izz)
    J = np.empty(pi.shape[:-1] + (4, 4))
    J[..., 0, :] = np.stack([half_tr - ixx, -ixy, -ixz, hx], -1)
    J[..., 1, :] = np.stack([-ixy, half_tr - iyy, -iyz, hy], -1)
    J[..., 2, :] = np.stack([-ixz, -iyz, half_tr - izz, hz], -1)
    J[..., 3, :] = np.stack([hx, hy, hz, m], -1)
    return J


def standard_from_pseudo(J) -> np.ndarray:
    """The standard parameters of a pseudo-inertia, I = tr(Sigma) 1 - Sigma, symmetrised (the
    same operations as phys_standard in csrc/pa_physical.h)."""
    tr = J[0, 0] + J[1, 1] + J[2, 2]
    return np.array([J[3, 3], 0.5 * (J[0, 3] + J[3, 0]), 0.5 * (J[1, 3] + J[3, 1]),
                     0.5 * (J[2, 3] + J[3, 2]), tr - J[0, 0], -0.5 * (J[0, 1] + J[1, 0]),
                     tr - J[1, 1], -0.5 * (J[0, 2] + J[2, 0]), -0.5 * (J[1, 2] + J[2, 1]),
                     tr - J[2, 2]])


def layout(pset) -> PhysicalLayout | None:
    """The projection's layout of a "physical" parameter set (None for the other modes)."""
    if pset is None or pset.mode != "physical":
        return None
    at, eps, mass_min, nonneg = [], [], [], []
    names = list(pset.names)
    lams = [np.linalg.eigvalsh(pseudo_inertia(body.pi)) for body in pset.chain.bodies]
    floor = EPS_FLOOR * max(max(lam.max() for lam in lams), 1e-300)
    for body, lam in zip(pset.chain.bodies, lams):
        joint = body.joint
        at.append(names.index(f"{joint}_m"))
        eps.append(float(max(MARGIN * lam.min(), floor)))
        mass_min.append(float(MARGIN * max(float(body.pi[0]), 0.0)))
        for q in pset.extras:
            nonneg.append(names.index(f"{joint}_{q}"))
    return PhysicalLayout(tuple(at), tuple(eps), tuple(mass_min), tuple(nonneg))


def body_ok(pi, eps, mass_min) -> bool:
    """Inside the hysteresis band: J - eps/2 positive definite and m >= mass_min."""
    if not pi[0] >= mass_min:
        return False
    try:
        np.linalg.cholesky(pseudo_inertia(pi) - 0.5 * eps * np.eye(4))
    except np.linalg.LinAlgError:
        return False
    return True


def jacobi_eigen(A):
    """(eigenvalues, V) of a symmetric 4x4 matrix by JACOBI_SWEEPS cyclic Jacobi sweeps: the
    same rotations, in the same order and arithmetic, as phys_eigen in csrc/pa_physical.h (the
    closed loops are sensitive enough that a different eigen-solver's rounding would show)."""
    A = [[float(A[i][j]) for j in range(4)] for i in range(4)]
    V = [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]
    for _ in range(JACOBI_SWEEPS):
        for p in range(3):
            for q in range(p + 1, 4):
                apq = A[p][q]
                if apq == 0.0:
                    continue
                tau = (A[q][q] - A[p][p]) / (2 * apq)
                t = (1.0 if tau >= 0 else -1.0) / (abs(tau) + math.sqrt(1 + tau * tau))
                c = 1 / math.sqrt(1 + t * t)
                sn = t * c
                for k in range(4):
                    akp, akq = A[k][p], A[k][q]
                    A[k][p], A[k][q] = c * akp - sn * akq, sn * akp + c * akq
                for k in range(4):
                    apk, aqk = A[p][k], A[q][k]
                    A[p][k], A[q][k] = c * apk - sn * aqk, sn * apk + c * aqk
                A[p][q] = A[q][p] = 0.0
                for k in range(4):
                    vkp, vkq = V[k][p], V[k][q]
                    V[k][p], V[k][q] = c * vkp - sn * vkq, sn * vkp + c * vkq
    return [A[k][k] for k in range(4)], V


def project(theta, lay: PhysicalLayout) -> np.ndarray:
    """theta with every body projected onto its consistent set (module docstring)."""
    theta = np.array(theta, float)
    for at, eps, mmin in zip(lay.at, lay.eps, lay.mass_min):
        pi = theta[at:at + 10]
        if not np.all(np.isfinite(pi)) or body_ok(pi, eps, mmin):
            continue
        lam, V = jacobi_eigen(pseudo_inertia(pi))
        lam = [x if x >= eps else eps for x in lam]
        J = np.zeros((4, 4))
        for a in range(4):
            for c in range(4):
                s = 0.0
                for k in range(4):
                    s += V[a][k] * lam[k] * V[c][k]
                J[a, c] = s
        J[3, 3] = max(J[3, 3], mmin)
        theta[at:at + 10] = standard_from_pseudo(J)
    for k in lay.nonneg:
        theta[k] = max(theta[k], 0.0)
    return theta


def consistent(theta, lay: PhysicalLayout, tol=0.0) -> bool:
    """Every body's J positive definite (eigenvalues > tol) and the extras >= 0."""
    for at in lay.at:
        if not np.linalg.eigvalsh(pseudo_inertia(theta[at:at + 10])).min() > tol:
            return False
    return all(theta[k] >= 0 for k in lay.nonneg)
