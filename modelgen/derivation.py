"""Symbolic derivation of the robot model from a spec (single source for C and Python).

For a spec with joints q (n) and parameters theta (p):

* M(q, theta): given (kind "mass-matrix"), symmetric and linear in theta;
* C(q, qd, theta): Christoffel form, C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) qd_i,
  so that Mdot - 2C is skew-symmetric (paper Eq. (1); the paper's Eq. (3) is *not* this form);
* G(q, theta) = dV/dq;
* Slotine-Li regressor Y(q, qd, v, a) with Y theta = M(q) a + C(q, qd) v + G(q), by linear extraction;
* EKF pieces on x = [q, qd, theta] (Eqs. 18-21): the residual r(q, qd, a) = M a + C(q, qd) qd + G,
  whose partial derivatives give F = df/dx without inverting M symbolically:
  qdd = M^-1 (tau - C qd - G)                                       (Eq. 19)
  d qdd/dq = -M^-1 dr/dq,  d qdd/dqd = -M^-1 dr/dqd,  d qdd/dtheta = -M^-1 Y(q, qd, qd, qdd).
  The noise input matrix is Gw = [[0, 0], [M^-1, 0], [0, I]]        (Eq. 21)
  M is factorised numerically in both the C kernels (LDL^T) and the Python model (Cholesky).
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from .errors import SpecError
from .specs import Spec


@dataclass
class Derivation:
    spec: Spec
    q: tuple            # joint position symbols (named after the spec's joints)
    qd: tuple           # joint velocity symbols
    v: tuple            # regressor "velocity" argument
    a: tuple            # regressor "acceleration" argument
    theta: tuple        # parameter symbols, in spec order
    M: sp.Matrix        # n x n
    C: sp.Matrix        # n x n, Christoffel form
    G: sp.Matrix        # n x 1
    V: sp.Expr          # potential energy
    Y: sp.Matrix        # n x p regressor in (q, qd, v, a)
    dr_dq: sp.Matrix    # n x n, d/dq [M a + C(q, qd) qd + G]
    dr_dqd: sp.Matrix   # n x n, d/dqd of the same
    Y_ekf: sp.Matrix    # n x p, Y(q, qd, qd, a) = d/dtheta of the same
    inverse_dynamics: sp.Matrix = None   # M a + C qd + G at the true theta, in (q, qd, a)
    backend = "sympy"

    @property
    def tau(self):
        return tuple(sp.Symbol(f"tau_{i}") for i in range(self.n))

    @property
    def bias(self):
        """h = C(q, qd) qd + G(q), the velocity and gravity torques of Eq. (19)."""
        return (self.C * sp.Matrix(self.qd) + self.G).applyfunc(sp.expand)

    @property
    def friction(self):
        return sp.zeros(self.n, 1)

    @property
    def Y0(self):
        """theta-free part of M a + C v + G: zero here (linearity is enforced above)."""
        return sp.zeros(self.n, 1)

    @property
    def ekf_J(self):
        return self.dr_dq.row_join(self.dr_dqd).row_join(self.Y_ekf)

    @property
    def w(self):
        """The weights of Y^T w."""
        return tuple(sp.Symbol(f"w_{i}") for i in range(self.n))

    def model_torque_forms(self):
        """{form: M a + C(q, qd) qd + G(q) at theta} (the computed torque of Eq. (13))."""
        return {"dense": self.M * sp.Matrix(self.a) + self.bias}

    def regressor_forms(self):
        """{form: (Y theta + Y0, Y^T w)}: here the products of the dense regressor."""
        return {"dense": (self.Y * sp.Matrix(self.theta) + self.Y0,
                          self.Y.T * sp.Matrix(self.w))}

    @property
    def Mdot(self):
        return sum((self.M.diff(qi) * qdi for qi, qdi in zip(self.q, self.qd)),
                   sp.zeros(self.n, self.n))

    @property
    def n(self):
        return len(self.q)

    @property
    def p(self):
        return len(self.theta)


def _is_zero(expr) -> bool:
    expr = sp.expand(expr)
    if expr == 0:
        return True
    return sp.simplify(expr) == 0


def _check_linear(spec, key, expr, theta):
    """Raise unless expr is a homogeneous linear function of theta."""
    at_zero = expr.subs({t: 0 for t in theta})
    if not _is_zero(at_zero):
        raise SpecError(spec.path, key, f"{expr} is not linear in the parameters: it has the "
                        f"theta-free term {sp.simplify(at_zero)} (Y*theta must reproduce it)")
    for i, ti in enumerate(theta):
        for tj in theta[i:]:
            second = sp.diff(expr, ti, tj)
            if not _is_zero(second):
                raise SpecError(spec.path, key, f"{expr} is not linear in the parameters "
                                f"(d2/d{ti}d{tj} = {sp.simplify(second)})")


def christoffel(M: sp.Matrix, q, qd) -> sp.Matrix:
    """C_kj = sum_i c_ijk qd_i with the Christoffel symbols of the first kind.

    For the Carleton robot's M of Eq. (5) this is the paper's Eq. (6); for planar2 it differs
    from the printed Eq. (3), which gives only the product C(q, qd) qd."""
    n = len(q)
    dM = [M.diff(qi) for qi in q]  # dM[i][k, j] = dM_kj / dq_i
    C = sp.zeros(n, n)
    for k in range(n):
        for j in range(n):
            C[k, j] = sp.expand(sum(
                sp.Rational(1, 2) * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * qd[i]
                for i in range(n)))
    return C


def derive(spec: Spec) -> Derivation:
    """Derive M, C, G, Y and the EKF pieces for a spec; raises SpecError if not linear in theta."""
    if spec.kind in ("serial", "urdf"):
        from .regular import check_regular
        from .rnea import derive_serial
        deriv = derive_serial(spec)
        check_regular(spec, deriv)   # massless links may leave a joint moving nothing
        return deriv
    names = spec.joints
    q = tuple(sp.Symbol(j, real=True) for j in names)
    qd = tuple(sp.Symbol(f"{j}_dot", real=True) for j in names)
    v = tuple(sp.Symbol(f"v_{j}", real=True) for j in names)
    a = tuple(sp.Symbol(f"a_{j}", real=True) for j in names)
    theta = tuple(sp.Symbol(p.name, real=True) for p in spec.parameters)
    consts = {sp.Symbol(c, real=True): sp.Integer(int(val)) if val.is_integer() else sp.Float(val)
              for c, val in spec.constants.items()}

    n = len(q)
    M = sp.Matrix(n, n, lambda i, j: sp.expand(spec.mass_matrix[i][j].subs(consts)))
    for i in range(n):
        for j in range(i, n):
            _check_linear(spec, f"model.mass_matrix[{i}][{j}]", M[i, j], theta)
    V = sp.expand(spec.potential.subs(consts))
    _check_linear(spec, "model.potential", V, theta)

    C = christoffel(M, q, qd)
    G = sp.Matrix([sp.expand(sp.diff(V, qi)) for qi in q])

    tau_reg = M * sp.Matrix(a) + C * sp.Matrix(v) + G
    Y = sp.Matrix(n, len(theta), lambda i, j: sp.expand(sp.diff(tau_reg[i], theta[j])))
    # residual for the EKF Jacobian: r(q, qd, a) = M a + C(q, qd) qd + G
    r = (M * sp.Matrix(a) + C * sp.Matrix(qd) + G).applyfunc(sp.expand)
    dr_dq = r.jacobian(q).applyfunc(sp.expand)
    dr_dqd = r.jacobian(qd).applyfunc(sp.expand)
    Y_ekf = Y.subs(dict(zip(v, qd)), simultaneous=True).applyfunc(sp.expand)
    true = {t: sp.Float(p.true) for t, p in zip(theta, spec.parameters)}
    tid = r.subs(true).applyfunc(sp.expand)
    return Derivation(spec=spec, q=q, qd=qd, v=v, a=a, theta=theta, M=M, C=C, G=G, V=V, Y=Y,
                      dr_dq=dr_dq, dr_dqd=dr_dqd, Y_ekf=Y_ekf, inverse_dynamics=tid)
