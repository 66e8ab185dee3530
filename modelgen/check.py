"""`modelgen check`: verify the physics identities of a derived model.

Properties (symbolic where exact, else at seeded random states):
  * M symmetric (symbolic);
  * M linear in theta with no theta-free term (symbolic);
  * M positive definite at the true theta over sampled q;
  * Mdot - 2C skew-symmetric, Mdot = sum_i dM/dq_i qd_i (symbolic);
  * regressor identity Y(q, qd, v, a) theta = M a + C(q, qd) v + G (symbolic).
A failed property names the spec key to blame (`CheckResult.key`, else the model's own key).
Non-physical link inertias never get here: loading the spec rejects them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from .derivation import Derivation
from .numeric import NumericModel
from .regular import null_joint


@dataclass
class CheckResult:
    name: str
    ok: bool
    detail: str
    key: str | None = None   # the spec key to blame if it fails (None: the model as a whole)


def _zero_matrix(mat: sp.Matrix) -> bool:
    return all(sp.simplify(sp.expand(e)) == 0 for e in mat)


def _numeric_checks(d, samples, seed) -> list[CheckResult]:
    """Serial robots (CasADi graphs): the same properties at seeded random states, plus the
    full column rank of the stacked regressor (theta identifiable)."""
    model = NumericModel(d)
    n, p = model.n, model.p
    rng = np.random.default_rng(seed)
    th = model.theta_true
    worst = {"sym": 0.0, "lin": 0.0, "pd": np.inf, "skew": 0.0, "reg": 0.0}
    worst_M = None
    rows = []
    for _ in range(samples):
        q = rng.uniform(-np.pi, np.pi, n)
        qd, v, a = rng.normal(0, 2, (3, n))
        M = model.mass_matrix(q, th)
        scale = max(1.0, np.abs(M).max())
        worst["sym"] = max(worst["sym"], np.abs(M - M.T).max())
        t1, t2 = rng.normal(size=(2, p))
        lin = model.mass_matrix(q, t1 + t2) - model.mass_matrix(q, t1) - model.mass_matrix(q, t2)
        worst["lin"] = max(worst["lin"], np.abs(lin).max() / scale,
                           np.abs(model.mass_matrix(q, 0 * th)).max())
        lam = np.linalg.eigvalsh(M).min()
        if lam < worst["pd"]:
            worst["pd"], worst_M = lam, M
        N = model.mass_matrix_dot(q, qd, th) - 2 * model.coriolis_matrix(q, qd, th)
        worst["skew"] = max(worst["skew"], np.abs(N + N.T).max() / scale)
        Y = model.regressor(q, qd, v, a)
        rhs = M @ a + model.coriolis_matrix(q, qd, th) @ v + model.gravity(q, th) \
            + model.friction(qd, th)
        worst["reg"] = max(worst["reg"], np.abs(Y @ th - rhs).max() / max(1.0, np.abs(rhs).max()))
        rows.append(model.regressor(q, qd, qd, a))
    mode = d.spec.parameter_set.mode if d.spec.parameter_set is not None else None
    sv = np.linalg.svd(np.vstack(rows), compute_uv=False)
    rank = int(np.sum(sv > 1e-10 * sv[0]))
    tol = 1e-10
    pd_key, pd_remark = None, ""
    if not worst["pd"] > 0:
        pd_key, joint = null_joint(d.spec, worst_M)
        pd_remark = f"; its null direction is mostly joint {joint!r}"
    return [
        CheckResult("M symmetric", worst["sym"] == 0.0, f"max |M - M^T| = {worst['sym']:.1e}"),
        CheckResult("M linear in theta", worst["lin"] < tol,
                    f"max relative |M(t1 + t2) - M(t1) - M(t2)|, |M(0)| = {worst['lin']:.1e}"),
        CheckResult("M positive definite at true theta", bool(worst["pd"] > 0),
                    f"min eigenvalue {worst['pd']:.6g} over {samples} seeded samples{pd_remark}",
                    pd_key),
        CheckResult("Mdot - 2C skew-symmetric", worst["skew"] < tol,
                    f"max relative |N + N^T| = {worst['skew']:.1e} (Mdot by AD)"),
        CheckResult("Y theta = M a + C v + G + friction", worst["reg"] < tol,
                    f"max relative residual {worst['reg']:.1e}"),
        CheckResult("theta identifiable (regressor full column rank)",
                    rank == p or mode in ("standard", "physical"),
                    f"rank {rank} of {p}, singular values {sv[-1]:.3g} .. {sv[0]:.3g}"
                    + (f" (not required of the {mode} set: {p - rank} directions are "
                       "unidentifiable by construction)" if mode in ("standard", "physical")
                       and rank < p else ""),
                    "model.parameters"),
    ]


def run_checks(deriv: Derivation, samples: int = 200, seed: int = 0) -> list[CheckResult]:
    d = deriv
    if d.backend == "casadi":
        return _numeric_checks(d, samples, seed)
    n = d.n
    results = []
    results.append(CheckResult("M symmetric", _zero_matrix(d.M - d.M.T), "symbolic"))
    hessian_zero = all(_zero_matrix(d.M.diff(ti).diff(tj)) for ti in d.theta for tj in d.theta)
    free_zero = _zero_matrix(d.M.subs({t: 0 for t in d.theta}))
    results.append(CheckResult("M linear in theta", hessian_zero and free_zero,
                               "symbolic: d2M/dtheta2 = 0 and M(theta=0) = 0"))

    model = NumericModel(d)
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
