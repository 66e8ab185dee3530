"""`[model]` of kind "serial": a DH or modified-DH table, one `[[model.links]]` per joint
(the keys are listed in modelgen/specs/serial.py)."""
from __future__ import annotations

from ..chain import chain_from_dh, inertial_problem
from ..errors import SpecError
from .common import EXTRAS, _number, _unknown_keys, _vector

LINK_KEYS = {"type", "a", "alpha", "d", "theta", "mass", "com", "inertia", "name",
             *EXTRAS}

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


