"""Numeric form of a derivation: its matrices as functions of numbers.

`NumericModel` lambdifies the expressions of a `Derivation` (SymPy, into scalar `math` code) or
a `SerialDerivation` (CasADi SX graphs, into a CasADi Function) and evaluates M, C, G, Y, Mdot,
the bias, the friction and the EKF residual derivatives at numeric arguments. `modelgen check`
tests the physics identities on it; `pyadapt.model.RobotModel` builds the Python reference
model (solves, EKF model) on top of it.
"""
from __future__ import annotations

import builtins
import math

import numpy as np

# the numeric functions of a derivation: (name, argument groups, Derivation attribute)
FUNCTIONS = (
    ("M", ("q", "theta"), "M"),
    ("C", ("q", "qd", "theta"), "C"),
    ("G", ("q", "theta"), "G"),
    ("Y", ("q", "qd", "v", "a"), "Y"),
    ("Y0", ("q", "qd", "v", "a"), "Y0"),     # list-mode serial specs only, else None
    ("Mdot", ("q", "qd", "theta"), "Mdot"),
    ("bias", ("q", "qd", "theta"), "bias"),
    ("friction", ("qd", "theta"), "friction"),
    ("J", ("q", "qd", "theta", "a"), "ekf_J"),
)


def _is_sympy(matrix) -> bool:
    return hasattr(matrix, "free_symbols")   # SymPy matrices; CasADi SX has no such attribute


def portable(args, matrix) -> dict:
    """A numeric function of the scalar arguments in a form that can be stored and evaluated
    later without SymPy: SymPy expressions as the Python source SymPy's lambdify writes (scalar
    `math` code) with the names it uses; CasADi SX graphs (serial robots) as a serialised CasADi
    Function."""
    rows, cols = matrix.shape
    if _is_sympy(matrix):
        import inspect

        import sympy as sp
        fn = sp.lambdify(args, list(matrix), modules="math", cse=True)
        names = {}
        for name in fn.__code__.co_names:
            value = fn.__globals__.get(name, vars(builtins).get(name))
            if callable(value) and getattr(math, getattr(value, "__name__", ""), None) is value:
                names[name] = ["math", value.__name__]
            elif isinstance(value, float):
                names[name] = ["float", repr(value)]
            elif value is not None and value is vars(builtins).get(name):
                names[name] = ["builtin", name]
            else:
                raise TypeError(f"lambdified code uses {name!r} = {value!r}")
        return {"kind": "python", "shape": [rows, cols], "source": inspect.getsource(fn),
                "names": names}
    import casadi as cs

    cfn = cs.Function("f", [cs.vertcat(*args)], [cs.densify(matrix)])
    return {"kind": "casadi", "shape": [rows, cols], "function": cfn.serialize()}


def evaluator(form: dict):
    """evaluate(*scalars) -> (rows, cols) array of a `portable` form."""
    rows, cols = form["shape"]
    if form["kind"] == "python":
        namespace = {}
        for name, (kind, value) in form["names"].items():
            namespace[name] = getattr(math, value) if kind == "math" else \
                float(value) if kind == "float" else vars(builtins)[value]
        exec(compile(form["source"], "<modelgen.numeric>", "exec"), namespace)  # noqa: S102
        fn = namespace["_lambdifygenerated"]

        def evaluate(*values):
            return np.array(fn(*values), dtype=float).reshape(rows, cols)
        return evaluate
    import casadi as cs

    cfn = cs.Function.deserialize(form["function"])

    def evaluate(*values):
        return np.array(cfn(np.array(values, dtype=float))).reshape(rows, cols)
    return evaluate


def is_zero(matrix) -> bool:
    """Structurally zero (SymPy matrix or CasADi SX)."""
    if _is_sympy(matrix):
        return matrix.is_zero_matrix is True
    import casadi as cs

    return bool(cs.densify(cs.cse(matrix)).is_zero())


def portable_functions(deriv) -> dict:
    """{name: portable form or None} of every entry of FUNCTIONS (None: structurally zero Y0)."""
    groups = {"q": deriv.q, "qd": deriv.qd, "v": deriv.v, "a": deriv.a, "theta": deriv.theta}
    out = {}
    for name, arg_groups, attr in FUNCTIONS:
        matrix = getattr(deriv, attr)
        if name == "Y0" and is_zero(matrix):
            out[name] = None
            continue
        out[name] = portable([s for g in arg_groups for s in groups[g]], matrix)
    return out


class NumericModel:
    """Numeric M, C, G, Y, Mdot, bias, friction and EKF residual Jacobian of one derivation.
    Arrays in, numpy arrays out. Built from a derivation, or (`from_forms`) from the stored
    `portable_functions` of one, without SymPy."""

    def __init__(self, deriv):
        self._deriv = deriv
        self.n, self.p = deriv.n, deriv.p
        self.theta_true = np.array([p.true for p in deriv.spec.parameters])
        self.forms = portable_functions(deriv)
        self._install(self.forms)

    def _install(self, forms: dict):
        for name, _, _ in FUNCTIONS:
            # Y0 None: identically zero and skipped (Lee-Khalil asks for it at every evaluation)
            setattr(self, f"_{name}", None if forms[name] is None else evaluator(forms[name]))

    @property
    def deriv(self):
        return self._deriv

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
