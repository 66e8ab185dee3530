"""Numeric form of a derivation: its matrices as functions of numbers.

`NumericModel` lambdifies the expressions of a `Derivation` (SymPy, into scalar `math` code) or
a `SerialDerivation` (CasADi SX graphs, into a CasADi Function) and evaluates M, C, G, Y, Mdot,
the bias, the friction and the EKF residual derivatives at numeric arguments. `modelgen check`
tests the physics identities on it; `pyadapt.model.RobotModel` builds the Python reference
model (solves, EKF model) on top of it.
"""
from __future__ import annotations

import numpy as np
import sympy as sp


def lambdify(args, matrix):
    """A numeric function of the scalar arguments: SymPy expressions are lambdified into
    `math` code; CasADi SX graphs (serial robots) become a CasADi Function."""
    rows, cols = matrix.shape
    if isinstance(matrix, sp.MatrixBase):
        fn = sp.lambdify(args, list(matrix), modules="math", cse=True)

        def evaluate(*values):
            return np.array(fn(*values), dtype=float).reshape(rows, cols)
        return evaluate
    import casadi as cs

    cfn = cs.Function("f", [cs.vertcat(*args)], [cs.densify(matrix)])

    def evaluate(*values):
        return np.array(cfn(np.array(values, dtype=float))).reshape(rows, cols)
    return evaluate


def is_zero(matrix) -> bool:
    """Structurally zero (SymPy matrix or CasADi SX)."""
    if isinstance(matrix, sp.MatrixBase):
        return matrix.is_zero_matrix is True
    import casadi as cs

    return bool(cs.densify(cs.cse(matrix)).is_zero())


class NumericModel:
    """Numeric M, C, G, Y, Mdot, bias, friction and EKF residual Jacobian of one derivation.
    Arrays in, numpy arrays out."""

    def __init__(self, deriv):
        self.deriv = deriv
        self.n, self.p = deriv.n, deriv.p
        self.theta_true = np.array([p.true for p in deriv.spec.parameters])
        q, qd, v, a, th = deriv.q, deriv.qd, deriv.v, deriv.a, deriv.theta
        self._M = lambdify(q + th, deriv.M)
        self._C = lambdify(q + qd + th, deriv.C)
        self._G = lambdify(q + th, deriv.G)
        self._Y = lambdify(q + qd + v + a, deriv.Y)
        # list-mode serial specs only; otherwise identically zero and skipped (Lee-Khalil's
        # control law asks for it at every evaluation)
        self._Y0 = None if is_zero(deriv.Y0) else lambdify(q + qd + v + a, deriv.Y0)
        self._Mdot = lambdify(q + qd + th, deriv.Mdot)
        self._bias = lambdify(q + qd + th, deriv.bias)
        self._friction = lambdify(qd + th, deriv.friction)
        self._J = lambdify(q + qd + th + a, deriv.ekf_J)

    # --- dynamics terms (Eq. 1) ---------------------------------------------------------
    def mass_matrix(self, q, theta):
        return self._M(*q, *theta)

    def coriolis_matrix(self, q, qd, theta):
        """Christoffel-form C(q, qd): Mdot - 2C is skew-symmetric."""
        return self._C(*q, *qd, *theta)

    def gravity(self, q, theta):
        return self._G(*q, *theta)[:, 0]

    def regressor(self, q, qd, v, a):
        """Slotine-Li regressor: Y theta = M(q) a + C(q, qd) v + G(q)."""
        return self._Y(*q, *qd, *v, *a)

    def regressor_offset(self, q, qd, v, a):
        """tau0 = M a + C v + G - Y theta: the torque of link quantities that are numbers
        (serial robots with `parameters = [list]`); zero for every other spec."""
        if self._Y0 is None:
            return np.zeros(self.n)
        return self._Y0(*q, *qd, *v, *a)[:, 0]

    def mass_matrix_dot(self, q, qd, theta):
        """dM/dt along qd."""
        return self._Mdot(*q, *qd, *theta)

    def bias(self, q, qd, theta):
        """h = C(q, qd) qd + G(q) (+ friction)."""
        return self._bias(*q, *qd, *theta)[:, 0]

    def friction(self, qd, theta):
        """Joint friction torques fv qd + fc sign(qd) (serial robots with friction columns)."""
        return self._friction(*qd, *theta)[:, 0]

    def residual_jacobian(self, q, qd, theta, a):
        """[dr/dq, dr/dqd, dr/dtheta] of r = M a + C(q, qd) qd + G (+ friction), n x (2n+p):
        the EKF's F = df/dx without inverting M symbolically (`modelgen.derive`)."""
        return self._J(*q, *qd, *theta, *a)
