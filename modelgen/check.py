"""`modelgen check`: verify the physics identities of a derived model.

Properties (symbolic where exact, else at seeded random states):
  * M symmetric (symbolic);
  * M linear in theta with no theta-free term (symbolic);
  * M positive definite at the true theta over sampled q;
  * Mdot - 2C skew-symmetric, Mdot = sum_i dM/dq_i qd_i (symbolic);
  * regressor identity Y(q, qd, v, a) theta = M a + C(q, qd) v + G (symbolic).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from .derive import Derivation


@dataclass
class CheckResult:
    name: str
    ok: bool
    detail: str


def _zero_matrix(mat: sp.Matrix) -> bool:
    return all(sp.simplify(sp.expand(e)) == 0 for e in mat)


def run_checks(deriv: Derivation, samples: int = 200, seed: int = 0) -> list[CheckResult]:
    from pyadapt.model import RobotModel

    d = deriv
    n = d.n
    results = []
    results.append(CheckResult("M symmetric", _zero_matrix(d.M - d.M.T), "symbolic"))
    hessian_zero = all(_zero_matrix(d.M.diff(ti).diff(tj)) for ti in d.theta for tj in d.theta)
    free_zero = _zero_matrix(d.M.subs({t: 0 for t in d.theta}))
    results.append(CheckResult("M linear in theta", hessian_zero and free_zero,
                               "symbolic: d2M/dtheta2 = 0 and M(theta=0) = 0"))

    model = RobotModel(d)
    rng = np.random.default_rng(seed)
    worst = np.inf
    worst_q = None
    for _ in range(samples):
        q = rng.uniform(-np.pi, np.pi, n)
        lam = np.linalg.eigvalsh(model.mass_matrix(q, model.theta_true)).min()
        if lam < worst:
            worst, worst_q = lam, q
    results.append(CheckResult(
        "M positive definite at true theta", bool(worst > 0),
        f"min eigenvalue {worst:.6g} over {samples} seeded samples (at q = "
        f"{np.array2string(worst_q, precision=4)})"))

    mdot = sum((d.M.diff(qi) * qdi for qi, qdi in zip(d.q, d.qd)), sp.zeros(n, n))
    N = mdot - 2 * d.C
    results.append(CheckResult("Mdot - 2C skew-symmetric", _zero_matrix(N + N.T), "symbolic"))

    lhs = d.Y * sp.Matrix(d.theta)
    rhs = d.M * sp.Matrix(d.a) + d.C * sp.Matrix(d.v) + d.G
    results.append(CheckResult("Y theta = M a + C v + G", _zero_matrix(lhs - rhs), "symbolic"))
    return results
