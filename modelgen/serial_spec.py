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

import math
import os
import re
from dataclasses import replace
from pathlib import Path

import sympy as sp

from .chain import EXTRA_NAMES, chain_from_dh, chain_from_urdf, inertial_problem
from . import untrusted
from .errors import SpecError
from .params import build_parameter_set
from .spec_common import Parameter, _finite_number, _identifier, _unknown_keys, parse_expression

EXTRAS = {"rotor_inertia": "ia", "viscous": "fv", "coulomb": "fc"}
COMMON_KEYS = {"kind", "gravity", "parameters", "extras", "initial", "bounds",
               "coulomb_velocity"}
SERIAL_KEYS = COMMON_KEYS | {"convention", "links"}
URDF_KEYS = COMMON_KEYS | {"file", "root", "tip", "lock"}
LINK_KEYS = {"type", "a", "alpha", "d", "theta", "mass", "com", "inertia", "name",
             *EXTRAS}
BOUND_FLOOR = 1e-2     # relative to the largest |true|: the floor of a bound's half-width


def _number(path, key, value, constants) -> float:
    if isinstance(value, bool):
        raise SpecError(path, key, f"expected a number, got {value!r}")
    if isinstance(value, (int, float)):
        out = float(value)
    else:
        symbols = {c: sp.Symbol(c, real=True) for c in constants}
        expr = parse_expression(path, key, value, symbols)
        expr = expr.subs({sp.Symbol(c, real=True): v for c, v in constants.items()})
        if expr.free_symbols:
            raise SpecError(path, key, f"{value!r} must evaluate to a number")
        out = float(expr)
    if not math.isfinite(out) or abs(out) > 1e12:
        raise SpecError(path, key, f"must be a finite number of sensible size, got {out!r}")
    return untrusted.check_real(SpecError, path, key, out)


def _vector(path, key, value, size, constants):
    if not isinstance(value, list) or len(value) != size:
        raise SpecError(path, key, f"expected a list of {size} numbers")
    return [_number(path, f"{key}[{i}]", v, constants) for i, v in enumerate(value)]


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


def _load_dh(path, model, joints, constants):
    convention = model.get("convention", "dh")
    if convention not in ("dh", "mdh"):
        raise SpecError(path, "model.convention", f"expected \"dh\" or \"mdh\", got {convention!r}")
    links = model.get("links")
    if not isinstance(links, list) or not links or not all(isinstance(x, dict) for x in links):
        raise SpecError(path, "model.links", "expected an array of tables [[model.links]]")
    if len(links) != len(joints):
        raise SpecError(path, "model.links", f"has {len(links)} links but there are "
                        f"{len(joints)} joints")
    parsed = []
    for i, link in enumerate(links):
        key = f"model.links[{i}]"
        _unknown_keys(path, key, link, LINK_KEYS)
        kind = link.get("type", "revolute")
        if kind not in ("revolute", "prismatic"):
            raise SpecError(path, f"{key}.type", f"expected \"revolute\" or \"prismatic\", got "
                            f"{kind!r}")
        for req in ("mass", "com", "inertia"):
            if req not in link:
                raise SpecError(path, f"{key}.{req}", "missing required key")
        entry = {"type": kind}
        for k in ("a", "alpha", "d", "theta"):
            entry[k] = _number(path, f"{key}.{k}", link.get(k, 0.0), constants)
        entry["mass"] = _number(path, f"{key}.mass", link["mass"], constants)
        if entry["mass"] < 0:
            raise SpecError(path, f"{key}.mass", f"must not be negative, got {entry['mass']}")
        entry["com"] = _vector(path, f"{key}.com", link["com"], 3, constants)
        entry["inertia"] = _vector(path, f"{key}.inertia", link["inertia"], 6, constants)
        ixx, iyy, izz, ixy, ixz, iyz = entry["inertia"]
        problem = inertial_problem(entry["mass"], [[ixx, ixy, ixz], [ixy, iyy, iyz],
                                                   [ixz, iyz, izz]])
        if problem:
            raise SpecError(path, f"{key}.inertia", f"link {i} (moved by joint {joints[i]!r}): "
                            f"inertia {problem}")
        entry["extras"] = {q: _number(path, f"{key}.{e}", link[e], constants)
                           for e, q in EXTRAS.items() if e in link}
        parsed.append(entry)
    gravity = _vector(path, "model.gravity", model.get("gravity", [0.0, 0.0, -9.81]), 3,
                      constants)
    return chain_from_dh(convention, parsed, joints, gravity), joints, b""


_SANITIZE = re.compile(r"[^A-Za-z0-9_]")


def _load_urdf(path, model, joints, constants):
    for req in ("file", "root", "tip"):
        if req not in model:
            raise SpecError(path, f"model.{req}", "missing required key")
        if not isinstance(model[req], str) or not model[req]:
            raise SpecError(path, f"model.{req}", "expected a non-empty string")
    # absolute but not resolved: a symlink loop is reported by the reader, not raised here
    urdf_file = Path(os.path.abspath(Path(path).parent / model["file"]))
    data = untrusted.read_limited(lambda _p, key, what: SpecError(path, key, what), urdf_file,
                                  "model.file", untrusted.MAX_URDF_BYTES,
                                  what=f"URDF file {str(urdf_file)!r}")
    lock = model.get("lock", {})
    if not isinstance(lock, dict):
        raise SpecError(path, "model.lock", "expected a table joint = position")
    lock = {k: _number(path, f"model.lock.{k}", v, constants) for k, v in lock.items()}
    for k in lock:
        if not isinstance(k, str) or len(k) > untrusted.MAX_NAME * 4:
            raise SpecError(path, "model.lock", f"joint name {str(k)[:20]!r}... is too long")
    gravity = _vector(path, "model.gravity", model.get("gravity", [0.0, 0.0, -9.81]), 3,
                      constants)
    try:
        chain = chain_from_urdf(path, "model.file", urdf_file, data, model["root"], model["tip"],
                                gravity, lock, joint_names=joints)
    except RecursionError:
        raise SpecError(path, "model.file", f"{urdf_file.name}: the link tree is nested too "
                        "deeply") from None
    if joints is None:
        joints = tuple(_identifier(path, f"joints (from {urdf_file.name})",
                                   _SANITIZE.sub("_", b.joint)) for b in chain.bodies)
        if len(set(joints)) != len(joints):
            raise SpecError(path, "joints", f"joint names from {urdf_file.name} collide after "
                            "sanitising; give `joints` explicitly")
        chain = replace(chain, bodies=tuple(replace(b, joint=j)
                                            for b, j in zip(chain.bodies, joints)))
    return chain, joints, data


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
