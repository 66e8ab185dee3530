"""The part of a URDF that dynamics needs: links with their <inertial>, joints with their type,
parent, child, <origin>, <axis>, <limit> and <dynamics>; nothing else (no meshes, no scene).

The XML has already passed `chain._check_urdf_xml` (well-formed, no DTD or entities, a <robot>
root, unique names, every joint with a type, a parent and a child), so this module reads the
values only, with URDF's defaults (absent <origin>: identity; absent <axis>: left to the caller,
which uses [1, 0, 0]) and an error naming the element for a value that is not a number.
Rotations follow URDF: rpy = (roll, pitch, yaw) about the fixed x, y, z axes, R = Rz Ry Rx.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class URDFValueError(ValueError):
    """A value of the URDF is missing or not a number; the message names the element."""


@dataclass(frozen=True)
class Inertial:
    origin: np.ndarray | None        # 4x4 (centre of mass frame in the link frame)
    mass: float | None
    inertia: np.ndarray | None       # 3x3 about the centre of mass, in the inertial frame


@dataclass(frozen=True)
class Link:
    name: str
    inertial: Inertial | None


@dataclass(frozen=True)
class Limit:
    effort: float | None
    lower: float | None
    upper: float | None


@dataclass(frozen=True)
class Dynamics:
    damping: float | None
    friction: float | None


@dataclass(frozen=True)
class Joint:
    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray | None        # 4x4 (child joint frame in the parent link frame)
    axis: np.ndarray | None
    limit: Limit | None
    dynamics: Dynamics | None


@dataclass(frozen=True)
class Robot:
    link_map: dict
    joint_map: dict


def _numbers(text, count, where):
    """The numbers of a whitespace-separated attribute; `count` None: any number of them (the
    caller checks, as chain._unit_axis does for <axis>)."""
    try:
        values = [float(v) for v in text.split()]
    except (AttributeError, ValueError):
        raise URDFValueError(f"{where}: expected numbers, got {text!r}") from None
    if count is not None and len(values) != count:
        raise URDFValueError(f"{where}: expected {count} numbers, got {text!r}")
    return values


def _number(elem, attr, where, required=True):
    text = elem.get(attr)
    if text is None:
        if required:
            raise URDFValueError(f"{where}: missing attribute {attr!r}")
        return None
    try:
        return float(text)
    except ValueError:
        raise URDFValueError(f"{where}: {attr}={text!r} is not a number") from None


def rpy_matrix(roll, pitch, yaw):
    cr, sr, cp, sp_, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                               math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp_ * sr - sy * cr, cy * sp_ * cr + sy * sr],
                     [sy * cp, sy * sp_ * sr + cy * cr, sy * sp_ * cr - cy * sr],
                     [-sp_, cp * sr, cp * cr]])


def _origin(elem, where):
    """The 4x4 transform of an <origin> child (None when there is none)."""
    o = elem.find("origin")
    if o is None:
        return None
    T = np.eye(4)
    T[:3, 3] = _numbers(o.get("xyz", "0 0 0"), 3, f"{where} <origin xyz>")
    T[:3, :3] = rpy_matrix(*_numbers(o.get("rpy", "0 0 0"), 3, f"{where} <origin rpy>"))
    return T


def _inertial(link, where):
    e = link.find("inertial")
    if e is None:
        return None
    mass = e.find("mass")
    inertia = e.find("inertia")
    I = None
    if inertia is not None:
        ixx, ixy, ixz, iyy, iyz, izz = (_number(inertia, k, f"{where} <inertia>") for k in
                                        ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"))
        I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    return Inertial(origin=_origin(e, f"{where} <inertial>"),
                    mass=None if mass is None else _number(mass, "value", f"{where} <mass>"),
                    inertia=I)


def parse(root) -> Robot:
    """A Robot from the checked <robot> element (an lxml or ElementTree element)."""
    links = {}
    for link in root.findall("link"):
        name = link.get("name")
        links[name] = Link(name, _inertial(link, f"link {name!r}"))
    joints = {}
    for j in root.findall("joint"):
        name = j.get("name")
        where = f"joint {name!r}"
        axis = j.find("axis")
        limit = j.find("limit")
        dyn = j.find("dynamics")
        joints[name] = Joint(
            name=name, type=j.get("type"), parent=j.find("parent").get("link"),
            child=j.find("child").get("link"), origin=_origin(j, where),
            axis=None if axis is None else np.array(_numbers(axis.get("xyz", "1 0 0"), None,
                                                             f"{where} <axis xyz>")),
            limit=None if limit is None else Limit(
                *(_number(limit, k, f"{where} <limit>", required=False)
                  for k in ("effort", "lower", "upper"))),
            dynamics=None if dyn is None else Dynamics(
                *(_number(dyn, k, f"{where} <dynamics>", required=False)
                  for k in ("damping", "friction"))))
    return Robot(link_map=links, joint_map=joints)
