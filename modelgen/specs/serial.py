"""`[model]` of kinds "serial" (DH tables) and "urdf".

serial::

    [model]
    kind = "serial"
    convention = "dh"               # or "mdh"
    gravity = [0, -9.81, 0]         # in the base frame
    parameters = "base"             # "standard" | "physical" | "base" | ["<joint>_<quantity>", ...]
                                    # physical: the standard set, every estimate kept physically
                                    # consistent (modelgen/physical.py)
    extras = ["rotor_inertia", "viscous"]   # optional extra regressor columns (+ "coulomb")
    coulomb_velocity = 0.02         # optional: Coulomb friction fc tanh(qd / 0.02) instead of
                                    # fc sign(qd) (smooth for observers and the EKF Jacobian)
    initial = 1.3                   # scale of the true values, or a list (one per parameter)
    bounds = 2.0                    # half-width of [true -+ bounds*max(|true|, floor)]
    [[model.links]]                 # one per joint, base to tip
    type = "revolute"               # or "prismatic" (the joint variable adds to theta or d)
    a = 0.4; alpha = 0.0; d = 0.0; theta = 0.0
    mass = 2.0; com = [-0.2, 0, 0]; inertia = [ixx, iyy, izz, ixy, ixz, iyz]   # about the COM
    rotor_inertia = 0.01; viscous = 0.1; coulomb = 0.05     # true values of the extras

urdf: `file` (relative to the spec), `root`, `tip`, `gravity` (default [0, 0, -9.81]),
`parameters`, `extras`, `initial`, `bounds`, and `lock = {joint = position}` for moving joints
that hang off the root..tip path (e.g. a gripper's fingers). Joint names come from the URDF
unless `joints` is given. Numbers may be expressions over `[constants]`.

True link data must be physical (`chain.inertial_problem`): mass >= 0 and the inertia about the
COM positive semidefinite with principal moments obeying the triangle inequality.

`[parameters.<name>]` tables are optional here and override `initial` and `bounds` of one
parameter of the chosen set (true values always come from the link data).
"""
from __future__ import annotations

from dataclasses import replace

from .. import untrusted
from ..chain import EXTRA_NAMES
from ..errors import SpecError
from ..params import build_parameter_set
from .common import EXTRAS, Parameter, _finite_number, _number, _unknown_keys
from .dh import _load_dh
from .urdf import _load_urdf

COMMON_KEYS = {"kind", "gravity", "parameters", "extras", "initial", "bounds",
               "coulomb_velocity"}
SERIAL_KEYS = COMMON_KEYS | {"convention", "links"}
URDF_KEYS = COMMON_KEYS | {"file", "root", "tip", "lock"}
BOUND_FLOOR = 1e-2     # relative to the largest |true|: the floor of a bound's half-width

def _extras(path, model):
    value = model.get("extras", [])
    if not isinstance(value, list):
        raise SpecError(path, "model.extras", f"expected a list out of {sorted(EXTRAS)}")
    out = []
    for i, e in enumerate(value):
        if e not in EXTRAS:
            raise SpecError(path, f"model.extras[{i}]", f"unknown extra {e!r} "
                            f"(allowed: {', '.join(EXTRAS)})")
        if EXTRAS[e] in out:
            raise SpecError(path, f"model.extras[{i}]", f"{e!r} is listed twice")
        out.append(EXTRAS[e])
    return tuple(q for q in EXTRA_NAMES if q in out)

def load_serial_model(path, kind, model, joints, constants, overrides):
    """Returns (Spec model fields, joints, parameters)."""
    _unknown_keys(path, "model", model, SERIAL_KEYS if kind == "serial" else URDF_KEYS)
    loader = _load_dh if kind == "serial" else _load_urdf
    chain, joints, source = loader(path, model, joints, constants)
    if "coulomb_velocity" in model:
        vs = _number(path, "model.coulomb_velocity", model["coulomb_velocity"], constants)
        if not vs > 0:
            raise SpecError(path, "model.coulomb_velocity", f"must be positive (a velocity "
                            f"scale, rad/s or m/s), got {vs}")
        chain = replace(chain, coulomb_velocity=vs)
    extras = _extras(path, model)
    mode = model.get("parameters", "base")
    if not (mode in ("standard", "physical", "base") or isinstance(mode, list)):
        raise SpecError(path, "model.parameters", f"expected \"standard\", \"physical\", \"base\" "
                        f"or a list of link quantities, got {mode!r}")
    if isinstance(mode, list) and not mode:
        raise SpecError(path, "model.parameters", "the list of unknown quantities is empty")
    pset = build_parameter_set(path, chain, mode, extras)
    p = len(pset.names)
    true = list(pset.true)
    init = model.get("initial", 1.0)
    if isinstance(init, list):
        if len(init) != p:
            raise SpecError(path, "model.initial", f"expected {p} values (one per parameter: "
                            f"{', '.join(pset.names)})")
        initial = [_finite_number(path, f"model.initial[{i}]", v) for i, v in enumerate(init)]
    else:
        scale = _finite_number(path, "model.initial", init)
        initial = [scale * t for t in true]
    width = _finite_number(path, "model.bounds", model.get("bounds", 2.0))
    if width <= 0:
        raise SpecError(path, "model.bounds", f"must be positive, got {width}")
    floor = BOUND_FLOOR * max([abs(t) for t in true] + [1e-6])
    bounds = [(t - width * max(abs(t), floor), t + width * max(abs(t), floor)) for t in true]
    if not isinstance(overrides, dict):
        raise SpecError(path, "parameters", "expected [parameters.<name>] tables")
    index = {nm: i for i, nm in enumerate(pset.names)}
    for nm, entry in overrides.items():
        key = f"parameters.{nm}"
        if nm not in index:
            raise SpecError(path, key, f"not a parameter of this model (parameters: "
                            f"{', '.join(pset.names)})")
        if not isinstance(entry, dict):
            raise SpecError(path, key, "expected a table with keys initial, bounds")
        _unknown_keys(path, key, entry, {"initial", "bounds", "description"})
        i = index[nm]
        if "initial" in entry:
            initial[i] = _finite_number(path, f"{key}.initial", entry["initial"])
        if "bounds" in entry:
            b = entry["bounds"]
            if not isinstance(b, list) or len(b) != 2:
                raise SpecError(path, f"{key}.bounds", "expected a list of two numbers [a, b]")
            bounds[i] = (_finite_number(path, f"{key}.bounds[0]", b[0]),
                         _finite_number(path, f"{key}.bounds[1]", b[1]))
    params = []
    for i, nm in enumerate(pset.names):
        lo, hi = bounds[i]
        where = f"parameters.{nm}" if nm in overrides else "model.bounds"
        if not lo < hi:
            raise SpecError(path, where, f"{nm}: lower bound {lo} must be below {hi}")
        if not lo <= true[i] <= hi:
            raise SpecError(path, where, f"{nm}: true value {true[i]} lies outside [{lo}, {hi}]")
        if not lo <= initial[i] <= hi:
            where = f"parameters.{nm}" if nm in overrides else "model.initial"
            raise SpecError(path, where, f"{nm}: initial {initial[i]} lies outside its bounds "
                            f"[{lo}, {hi}]")
        for what, value in (("true value", true[i]), ("initial", initial[i]),
                            ("lower bound", lo), ("upper bound", hi)):
            problem = untrusted.real_range_problem(value)
            if problem:   # these become literals of the generated C (float build included)
                raise SpecError(path, f"parameters.{nm}", f"{what}: {problem} (from the "
                                "link data)")
        params.append(Parameter(nm, float(true[i]), float(initial[i]), (float(lo), float(hi))))
    return {"chain": chain, "parameter_set": pset, "source_bytes": source}, joints, tuple(params)
