"""Numeric robot model evaluated from the symbolic derivation (the Python reference's model).

`RobotModel` evaluates the expressions of `modelgen.derive` (M, C, G, Y and the EKF residual
derivatives) through their numeric form, `modelgen.numeric.NumericModel`. Everything that needs
M^-1 uses a numeric solve, exactly as the generated C does:

* forward dynamics, Eq. (19): qdd = M^-1 (tau - C(q, qd) qd - G(q));
* EKF model on x = [q, qd, theta], Eq. (18): f = [qd, qdd, 0];
* F = df/dx with d qdd/dq = -M^-1 dr/dq, d qdd/dqd = -M^-1 dr/dqd,
  d qdd/dtheta = -M^-1 Y(q, qd, qd, qdd), where r = M a + C qd + G at a = qdd;
* Gw = [[0, 0], [M^-1, 0], [0, I]], Eq. (21).
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import tomllib
from functools import lru_cache
from pathlib import Path

import numpy as np

import modelgen
from modelgen.numeric import FUNCTIONS, NumericModel

from pyadapt.paths import ROBOTS_DIR
CACHE_FORMAT = 1   # bump when the stored form changes


class RobotModel(NumericModel):
    """Numeric M, C, G, Y and EKF pieces of one robot. Arrays in, numpy arrays out.
    The derivation's numeric form (M, C, G, Y, Mdot, bias, friction) is
    `modelgen.numeric.NumericModel`; this class adds the spec's data, the solves by M and the
    EKF model. A model read from the cache (`load_robot`) loads its `spec` and `deriv`
    (SymPy, the URDF parser) only when they are asked for."""

    def __init__(self, deriv):
        super().__init__(deriv)
        self._spec = deriv.spec
        self._set_meta(spec_meta(deriv.spec))

    def _set_meta(self, meta: dict):
        self.meta = meta   # spec_meta: what the cache stores
        self.name = meta["name"]
        self.spec_path = Path(meta["path"])
        self.spec_sha256 = meta["sha256"]
        self.n, self.p = meta["n"], meta["p"]
        self.joints = list(meta["joints"])
        self.joint_types = list(meta["joint_types"])
        self.parameter_names = list(meta["parameter_names"])
        self.theta_true = np.array(meta["theta_true"], float)
        self.theta_initial = np.array(meta["theta_initial"], float)
        self.bounds = np.array(meta["bounds"], float).reshape(self.p, 2)
        # parameters = "physical": the projection's layout (modelgen.physical), else None
        self.physical = None if meta["physical"] is None else \
            _physical_layout(**{k: tuple(v) for k, v in meta["physical"].items()})
        self.torque_limit = None if meta["torque_limit"] is None else \
            np.array(meta["torque_limit"], float)

    @classmethod
    def from_stored(cls, meta: dict, forms: dict) -> "RobotModel":
        """A model from `spec_meta` and `portable_functions` (the cache), without SymPy."""
        model = cls.__new__(cls)
        model._spec = model._deriv = None
        model.forms = forms
        model._install(forms)
        model._set_meta(meta)
        return model

    @property
    def spec(self):
        if self._spec is None:
            self._spec = modelgen.load_spec(self.spec_path)
        return self._spec

    @property
    def deriv(self):
        if self._deriv is None:
            self._deriv = modelgen.derive(self.spec)
        return self._deriv

    def units(self, joint: int) -> tuple[str, str]:
        """(position unit, force unit) of one joint: ("rad", "Nm") or ("m", "N")."""
        return ("m", "N") if self.joint_types[joint] == "prismatic" else ("rad", "Nm")

    @classmethod
    def from_spec(cls, path) -> "RobotModel":
        """The model of a spec file: from the cache when this content (spec, URDF, generator)
        was loaded before, else derived and stored."""
        key = cache_key(path)
        stored = read_cached(key, path) if key else None
        if stored is not None:
            return stored
        model = cls(modelgen.derive(modelgen.load_spec(path)))
        if key:
            write_cached(key, model)
        return model

    # --- dynamics terms (Eq. 1); M, C, G, Y, Mdot, bias, friction: NumericModel -------
    def computed_torque(self, q, qd, theta, v):
        """Eq. (13): T = M(q) v + C(q, qd) qd + G(q) (+ friction) at theta, as the C core's
        computed_torque (M and the bias kernel)."""
        return self.mass_matrix(q, theta) @ v + self.bias(q, qd, theta)

    def inverse_dynamics(self, q, qd, qdd, theta=None):
        """Eq. (1): T = M qdd + C qd + G (+ friction of serial robots); theta defaults to the
        true parameters."""
        theta = self.theta_true if theta is None else theta
        return self.mass_matrix(q, theta) @ qdd + self.bias(q, qd, theta)

    def forward_dynamics(self, q, qd, tau, theta):
        """Eq. (19): qdd = M^-1 (tau - C qd - G) by a Cholesky solve."""
        L = cholesky(self.mass_matrix(q, theta))
        return chol_solve(L, np.asarray(tau, float) - self.bias(q, qd, theta))

    def solve_mass(self, q, theta, b):
        """M(q, theta)^-1 b by a Cholesky solve."""
        return chol_solve(cholesky(self.mass_matrix(q, theta)), np.asarray(b, float))

    # --- EKF model on x = [q, qd, theta] (Eqs. 18-21) -----------------------------------
    def split(self, x):
        n = self.n
        return x[:n], x[n:2 * n], x[2 * n:]

    def ekf_model(self, x, tau):
        """(f, F, Gw) of Eqs. (18)-(21) at (x, tau) with one factorisation of M."""
        n, p = self.n, self.p
        q, qd, th = self.split(np.asarray(x, float))
        L = cholesky(self.mass_matrix(q, th))
        qdd = chol_solve(L, np.asarray(tau, float) - self.bias(q, qd, th))
        f = np.concatenate([qd, qdd, np.zeros(p)])                       # Eq. (18)
        F = np.zeros((2 * n + p, 2 * n + p))                             # [[0, I, 0],
        F[:n, n:2 * n] = np.eye(n)                                       #  [dqdd/dx],
        F[n:2 * n, :] = -chol_solve(L, self.residual_jacobian(q, qd, th, qdd))  # [0, 0, 0]]
        Gw = np.zeros((2 * n + p, n + p))                                # Eq. (21)
        Gw[n:2 * n, :n] = chol_solve(L, np.eye(n))
        Gw[2 * n:, n:] = np.eye(p)
        return f, F, Gw

    def ekf_f(self, x, tau):
        """Eq. (18): f(x, T) = [qd, qdd, 0] with qdd from Eq. (19)."""
        q, qd, th = self.split(np.asarray(x, float))
        return np.concatenate([qd, self.forward_dynamics(q, qd, tau, th), np.zeros(self.p)])

    def ekf_jacobian(self, x, tau):
        """F = df/dx (2n+p square), block structure [[0, I, 0], [dqdd/dx], [0, 0, 0]]."""
        return self.ekf_model(x, tau)[1]

    def ekf_noise_input(self, x):
        """Eq. (21): Gw = [[0, 0], [M^-1, 0], [0, I]], (2n+p) x (n+p)."""
        return self.ekf_model(x, np.zeros(self.n))[2]


def cholesky(M):
    """Lower Cholesky factor of a small SPD matrix (plain loops: for n <= 7 this is several
    times faster than numpy.linalg's per-call overhead). Raises LinAlgError if not PD."""
    n = M.shape[0]
    L = np.zeros_like(M)
    for j in range(n):
        s = M[j, j] - L[j, :j] @ L[j, :j]
        if not s > 0 or not np.isfinite(s):
            raise np.linalg.LinAlgError("mass matrix is not positive definite")
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            L[i, j] = (M[i, j] - L[i, :j] @ L[j, :j]) / d
    return L


def chol_solve(L, b):
    """Solve L L^T x = b for b of shape (n,) or (n, m)."""
    n = L.shape[0]
    y = np.array(b, dtype=float)
    for i in range(n):
        y[i] = (y[i] - L[i, :i] @ y[:i]) / L[i, i]
    for i in range(n - 1, -1, -1):
        y[i] = (y[i] - L[i + 1:, i] @ y[i + 1:]) / L[i, i]
    return y


def _physical_layout(**fields):
    from modelgen.physical import PhysicalLayout
    return PhysicalLayout(**fields)


def spec_meta(spec) -> dict:
    """What RobotModel keeps of a spec, as JSON values."""
    from dataclasses import asdict

    from modelgen.physical import layout
    physical = layout(spec.parameter_set)
    return {"name": spec.name, "path": str(spec.path), "sha256": spec.sha256, "n": spec.n,
            "p": spec.p, "joints": list(spec.joints), "joint_types": list(spec.joint_types),
            "parameter_names": [p.name for p in spec.parameters],
            "theta_true": [float(p.true) for p in spec.parameters],
            "theta_initial": [float(p.initial) for p in spec.parameters],
            "bounds": [[float(b) for b in p.bounds] for p in spec.parameters],
            "physical": None if physical is None else
            {k: list(v) for k, v in asdict(physical).items()},
            "torque_limit": None if spec.torque_limit is None else list(spec.torque_limit)}


# --- the numeric-model cache: <cache>/models/<key>.json -------------------------------------
def cache_key(path) -> str | None:
    """Key of a spec's numeric model: its bytes, those of the URDF it names, modelgen's
    sources and CACHE_FORMAT; None when the spec cannot be read cheaply (load_spec then gives
    the error)."""
    from modelgen.version import source_digest
    try:
        raw = Path(path).read_bytes()
        model = tomllib.loads(raw.decode("utf-8")).get("model", {})
        digest = hashlib.sha256(raw)
        if isinstance(model, dict) and model.get("kind") == "urdf":
            urdf = model.get("file")
            if not isinstance(urdf, str):
                return None
            digest.update(Path(os.path.abspath(Path(path).parent / urdf)).read_bytes())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, ValueError):
        return None
    return hashlib.sha256(f"{CACHE_FORMAT} {digest.hexdigest()} {source_digest()}".encode()
                          ).hexdigest()


def _cache_file(key: str) -> Path:
    from pyadapt.paths import cache_dir
    return cache_dir() / "models" / f"{key[:32]}.json"


def read_cached(key: str, path) -> RobotModel | None:
    try:
        data = json.loads(_cache_file(key).read_text())
    except (OSError, ValueError):
        return None
    if data.get("key") != key or set(data.get("forms", {})) != {f[0] for f in FUNCTIONS}:
        return None
    meta = {**data["meta"], "path": str(path)}   # the same content may live elsewhere
    return RobotModel.from_stored(meta, data["forms"])


def write_cached(key: str, model: RobotModel):
    """Store atomically (a private file and a rename: several processes may write at once);
    a cache that cannot be written is skipped."""
    target = _cache_file(key)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp_", dir=target.parent)
        with os.fdopen(fd, "w") as fh:
            json.dump({"key": key, "meta": model.meta, "forms": model.forms}, fh)
        os.replace(tmp, target)
    except OSError:
        pass


@lru_cache(maxsize=None)
def load_robot(name_or_path: str) -> RobotModel:
    """A bundled robot by name (robots/<name>.toml) or any spec path; cached."""
    path = Path(name_or_path)
    if not path.suffix:
        path = ROBOTS_DIR / f"{name_or_path}.toml"
    return RobotModel.from_spec(path)
