"""Robot spec loading and validation.

A spec is a TOML file. `load_spec` parses it, validates every key and returns a `Spec`.
Every problem raises `SpecError` naming the file, the key and what is wrong; nothing is
written anywhere by loading. The model kinds are listed in `MODEL_KINDS`; the `[model]` of
kinds "serial" and "urdf" is loaded by `modelgen.specs.serial` (with `dh` and
`urdf`), that of kind "mass-matrix" by `modelgen.specs.mass_matrix`; `common` holds the shared
field parsing.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import sympy as sp

from .. import untrusted
from ..errors import SpecError
from .common import NAME_RE, Parameter, _finite_number, _identifier, _unknown_keys
from .mass_matrix import _load_mass_matrix_model, _load_parameters

TOP_LEVEL_KEYS = {"name", "description", "joints", "model", "parameters", "constants", "limits",
                  "sensors"}
LIMIT_KEYS = {"torque", "position"}


@dataclass(frozen=True)
class Spec:
    """A validated robot spec."""

    path: Path
    name: str
    description: str
    joints: tuple[str, ...]
    kind: str
    parameters: tuple[Parameter, ...]
    constants: dict
    torque_limit: tuple[float, ...] | None
    sha256: str
    # kind = "mass-matrix": parsed SymPy expressions in joint, parameter and constant symbols
    mass_matrix: tuple[tuple[sp.Expr, ...], ...] = field(default=())
    potential: sp.Expr = sp.Integer(0)
    # kinds "serial" and "urdf": the kinematic chain and the parameter set (modelgen.params)
    chain: object = None
    parameter_set: object = None
    # [limits] position and [sensors] (modelgen.gains: model-based default gains)
    position_limit: tuple | None = None
    sensors: object = None

    @property
    def n(self) -> int:
        return len(self.joints)

    @property
    def p(self) -> int:
        return len(self.parameters)

    @property
    def joint_types(self) -> tuple[str, ...]:
        """"revolute" or "prismatic" per joint (mass-matrix specs: all revolute)."""
        if self.chain is None:
            return ("revolute",) * self.n
        return tuple(b.type for b in self.chain.bodies)

MODEL_KINDS = ("mass-matrix", "serial", "urdf")

def _joint_names(path, joints) -> tuple:
    if not isinstance(joints, list) or not joints:
        raise SpecError(path, "joints", "expected a non-empty list of joint names")
    if len(joints) > untrusted.MAX_JOINTS:
        raise SpecError(path, "joints", f"{len(joints)} joints (at most {untrusted.MAX_JOINTS})")
    joints = tuple(_identifier(path, f"joints[{i}]", j) for i, j in enumerate(joints))
    if len(set(joints)) != len(joints):
        dup = next(j for j in joints if joints.count(j) > 1)
        raise SpecError(path, "joints", f"duplicate joint name {dup!r}")
    return joints

def load_spec(path) -> Spec:
    """Load and validate a robot spec; raises SpecError on any problem."""
    path = Path(path)
    raw_bytes = untrusted.read_limited(SpecError, path, None, untrusted.MAX_SPEC_BYTES)
    data = untrusted.parse_toml(SpecError, path, raw_bytes)
    if not data:
        raise SpecError(path, None, "empty spec (expected keys name, joints, model, parameters)")
    _unknown_keys(path, "", data, TOP_LEVEL_KEYS)
    for required in ("name", "model"):
        if required not in data:
            raise SpecError(path, required, "missing required key")
    model = data["model"]
    if not isinstance(model, dict):
        raise SpecError(path, "model", "expected a table")
    if "kind" not in model:
        raise SpecError(path, "model.kind", "missing required key")
    kind = model["kind"]
    if not isinstance(kind, str) or kind not in MODEL_KINDS:
        raise SpecError(path, "model.kind",
                        f"unknown kind {kind!r} (expected one of {', '.join(MODEL_KINDS)})")
    required = ("joints", "parameters") if kind == "mass-matrix" else \
        (("joints",) if kind == "serial" else ())
    for key in required:
        if key not in data:
            raise SpecError(path, key, "missing required key")

    name = data["name"]
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise SpecError(path, "name", f"{name!r} is not a valid C identifier prefix "
                        f"(pattern {NAME_RE.pattern})")
    if name == "pa" or name.startswith("pa_"):
        raise SpecError(path, "name", f"{name!r} collides with the C runtime's pa_ prefix")
    untrusted.check_c_name(SpecError, path, "name", name, untrusted.MAX_ROBOT_NAME)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SpecError(path, "description", "expected a string")
    if len(description) > untrusted.MAX_DESCRIPTION:
        raise SpecError(path, "description", f"{len(description)} characters (at most "
                        f"{untrusted.MAX_DESCRIPTION})")

    joints = None
    if "joints" in data:
        joints = _joint_names(path, data["joints"])
    constants_raw = data.get("constants", {})
    if not isinstance(constants_raw, dict):
        raise SpecError(path, "constants", "expected a table of name = number")
    constants = {}
    for cname, value in constants_raw.items():
        _identifier(path, f"constants.{cname}", cname)
        constants[cname] = _finite_number(path, f"constants.{cname}", value)

    model_fields = {}
    if kind == "mass-matrix":
        parameters = _load_parameters(path, data["parameters"])
    else:
        from .serial import load_serial_model

        model_fields, joints, parameters = load_serial_model(
            path, kind, model, joints, constants, data.get("parameters", {}))
    names = {}
    for section, group in (("joints", joints), ("parameters", [p.name for p in parameters]),
                           ("constants", list(constants))):
        for item in group:
            if item in names:
                raise SpecError(path, f"{section}.{item}",
                                f"name {item!r} is already used in {names[item]}")
            names[item] = section

    if kind == "mass-matrix":
        symbols = {j: sp.Symbol(j, real=True) for j in joints}
        symbols.update({p.name: sp.Symbol(p.name, real=True) for p in parameters})
        symbols.update({c: sp.Symbol(c, real=True) for c in constants})
        model_fields = _load_mass_matrix_model(path, model, joints, symbols)

    torque_limit = None
    limits = data.get("limits", {})
    if not isinstance(limits, dict):
        raise SpecError(path, "limits", "expected a table")
    _unknown_keys(path, "limits", limits, LIMIT_KEYS)
    if "torque" in limits:
        torque = limits["torque"]
        if not isinstance(torque, list) or len(torque) != len(joints):
            raise SpecError(path, "limits.torque", f"expected a list of {len(joints)} numbers")
        torque_limit = tuple(_finite_number(path, f"limits.torque[{i}]", t)
                             for i, t in enumerate(torque))
        bad = [t for t in torque_limit if t <= 0]
        if bad:
            raise SpecError(path, "limits.torque", f"limits must be positive, got {bad[0]}")
    elif model_fields.get("chain") is not None:
        efforts = [b.effort for b in model_fields["chain"].bodies]
        if all(e is not None for e in efforts):   # URDF <limit effort>
            torque_limit = tuple(efforts)

    from ..gains import load_position_limit, load_sensors
    position_limit = load_position_limit(path, limits.get("position"), joints,
                                         model_fields.get("chain"))
    sensors = load_sensors(path, data.get("sensors", {}))

    digest = hashlib.sha256(raw_bytes)
    digest.update(model_fields.pop("source_bytes", b""))   # the URDF, for kind "urdf"
    return Spec(path=path, name=name, description=description, joints=joints, kind=kind,
                parameters=parameters, constants=constants, torque_limit=torque_limit,
                sha256=digest.hexdigest(), position_limit=position_limit, sensors=sensors,
                **model_fields)
