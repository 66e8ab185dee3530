"""`[model]` of kind "urdf": a URDF file (read by modelgen/urdf.py), its root..tip path and
locked side joints (the keys are listed in modelgen/specs/serial.py)."""
from __future__ import annotations

import os
import re
from dataclasses import replace
from pathlib import Path

from .. import untrusted
from ..chain import chain_from_urdf
from ..errors import SpecError
from .common import _identifier, _number, _vector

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


