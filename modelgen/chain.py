"""Kinematic chains of serial robots: DH tables and URDF files reduced to one form.

Every moving body i is reached from its parent body's frame by a fixed transform X_i (rotation
R, translation p, numbers) followed by the joint motion about/along a unit axis through the
origin of the resulting *joint frame*; body i's frame is that joint frame after the motion.

* standard DH (`convention = "dh"`): T_i = Rz(theta_i + q) Tz(d_i) Tx(a_i) Rx(alpha_i); the
  fixed part after the motion, X_post = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i), is carried
  into the next body's X_{i+1}, and link i's inertia, given in DH frame i, is moved into the
  joint frame by the (linear, numeric) inertia transform of `inertia_transform`;
* modified DH (`"mdh"`): T_i = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i) . joint(q);
* URDF: X_i is the joint's <origin>; fixed joints are merged (their links' inertias added to the
  moving body they hang on), links beyond the tip and locked joints likewise.

The inertial data of body i is the standard parameter vector of that body in its own frame
(Pinocchio's order): pi = [m, m cx, m cy, m cz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz], the rotational
inertia taken about the frame origin, so the dynamics are linear in pi.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import SpecError

STANDARD_NAMES = ("m", "mx", "my", "mz", "ixx", "ixy", "iyy", "ixz", "iyz", "izz")
EXTRA_NAMES = ("ia", "fv", "fc")   # rotor inertia, viscous and Coulomb friction (per joint)
SNAP_TOL = 1e-9   # URDFs print pi/2 to ~11 digits: rotation entries this close to 0/+-1 snap
INERTIA_RTOL = 1e-9   # principal moments (and triangle slack) down to -1e-9 max|I| count as 0


@dataclass(frozen=True)
class Body:
    joint: str                      # spec joint name
    type: str                       # "revolute" | "prismatic"
    R: tuple                        # 3x3 fixed rotation parent body frame -> joint frame
    p: tuple                        # 3 fixed translation (parent body frame coordinates)
    axis: tuple                     # unit joint axis in the joint frame
    pi: tuple                       # 10 standard parameters in the link's own frame
    to_joint: tuple | None = None   # 10x10 map link-frame pi -> joint-frame pi (DH), else None
    extras: dict = field(default_factory=dict)   # true ia, fv, fc
    effort: float | None = None     # actuator limit from the URDF
    position_range: tuple | None = None   # URDF <limit lower upper> (gain rules sample M there)


@dataclass(frozen=True)
class Chain:
    bodies: tuple
    gravity: tuple                  # gravity vector in the root frame
    coulomb_velocity: float = 0.0   # v_s > 0: Coulomb friction fc tanh(qd / v_s), else fc sign(qd)
    notes: tuple = ()               # remarks for the build output (massless links)

    @property
    def n(self):
        return len(self.bodies)


# --- small rigid-body helpers (numbers) ------------------------------------------------------
def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rot(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], float)
    if axis == "z":
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], float)
    raise ValueError(axis)


def snap(a, tol=SNAP_TOL):
    """Entries within tol of 0, +1 or -1 become exact (keeps the generated code free of
    1e-17 * x terms; the change is below the 1e-9 oracle tolerance)."""
    a = np.array(a, dtype=float)
    for target in (0.0, 1.0, -1.0):
        a[np.abs(a - target) < tol] = target
    return a


def pi_from_inertial(mass, com, inertia_com) -> np.ndarray:
    """Standard parameters about the frame origin from mass, centre of mass and the rotational
    inertia about the centre of mass (all in the same frame): I_O = I_c + m S(c)^T S(c)."""
    c = np.asarray(com, float)
    S = skew(c)
    I_o = np.asarray(inertia_com, float) + mass * S.T @ S
    return np.array([mass, *(mass * c), I_o[0, 0], I_o[0, 1], I_o[1, 1], I_o[0, 2], I_o[1, 2],
                     I_o[2, 2]])


def inertial_problem(mass, inertia_com):
    """Why (mass >= 0, 3x3 rotational inertia about the centre of mass) is not a physical rigid
    body, or None. A massless body has zero inertia; else the principal moments (eigenvalues)
    are >= 0 and each is at most the sum of the other two (equivalently the density second
    moment tr(I)/2 1 - I is PSD), both up to INERTIA_RTOL * max|I|. The matrix is symmetric by
    construction (built from six numbers)."""
    I = np.asarray(inertia_com, float)
    scale = float(np.abs(I).max())
    if mass == 0:
        return None if scale == 0 else f"is not zero but the mass is 0 (max |I| = {scale:.6g})"
    moments = np.linalg.eigvalsh(I)   # ascending
    shown = ", ".join(f"{m:.6g}" for m in moments)
    tol = INERTIA_RTOL * scale
    if moments[0] < -tol:
        return (f"is not positive semidefinite: principal moments {shown} (about the centre of "
                "mass; all must be >= 0)")
    if moments[2] > moments[0] + moments[1] + tol:
        excess = moments[2] - moments[0] - moments[1]
        return (f"breaks the triangle inequality: principal moments {shown}, and "
                f"{moments[2]:.6g} > {moments[0]:.6g} + {moments[1]:.6g} by {excess:.3g} (each "
                "must be at most the sum of the other two)")
    return None


def pi_parts(pi):
    """(m, h = m c, I_O 3x3) from a standard parameter vector."""
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = pi
    return m, np.array([hx, hy, hz]), np.array([[ixx, ixy, ixz], [ixy, iyy, iyz],
                                                 [ixz, iyz, izz]])


def transform_pi(pi, R, p) -> np.ndarray:
    """Standard parameters of a body in frame A from those in frame B, T_AB = (R, p):
    h_A = R h_B + m p, I_A = R I_B R^T + m S(p)^T S(p) + S(R h_B)^T S(p) + S(p)^T S(R h_B)."""
    m, h, I_b = pi_parts(pi)
    Rh = R @ h
    Sp, Srh = skew(p), skew(Rh)
    I_a = R @ I_b @ R.T + m * Sp.T @ Sp + Srh.T @ Sp + Sp.T @ Srh
    ha = Rh + m * np.asarray(p, float)
    return np.array([m, *ha, I_a[0, 0], I_a[0, 1], I_a[1, 1], I_a[0, 2], I_a[1, 2], I_a[2, 2]])


def inertia_transform(R, p) -> np.ndarray:
    """The 10x10 matrix of `transform_pi` (it is linear in pi)."""
    return snap(np.column_stack([transform_pi(e, R, p) for e in np.eye(10)]), 1e-15)


def _tuple(a):
    a = np.asarray(a, float)
    return tuple(tuple(float(x) for x in row) for row in a) if a.ndim == 2 else \
        tuple(float(x) for x in a)


# --- DH tables --------------------------------------------------------------------------------
def chain_from_dh(convention: str, links: list, joints, gravity) -> Chain:
    """`links`: dicts with type, a, alpha, d, theta, mass, com, inertia (about the COM, link
    frame: [ixx, iyy, izz, ixy, ixz, iyz]) and extras {ia, fv, fc}."""
    bodies = []
    carry_R, carry_p = np.eye(3), np.zeros(3)   # standard DH: X_post of the previous link
    for joint, link in zip(joints, links):
        ixx, iyy, izz, ixy, ixz, iyz = link["inertia"]
        Ic = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        pi = pi_from_inertial(link["mass"], link["com"], Ic)
        a, alpha, d, theta = link["a"], link["alpha"], link["d"], link["theta"]
        if convention == "dh":
            R, p = carry_R, carry_p
            post_R = rot("z", theta) @ rot("x", alpha)
            post_p = np.array([a * math.cos(theta), a * math.sin(theta), d])
            to_joint = inertia_transform(snap(post_R), snap(post_p, 1e-15))
            carry_R, carry_p = snap(post_R), snap(post_p, 1e-15)
        else:  # mdh: Rx(alpha) Tx(a) Rz(theta) Tz(d), then the joint
            R = rot("x", alpha) @ rot("z", theta)
            p = np.array([a, 0.0, 0.0]) + rot("x", alpha) @ np.array([0.0, 0.0, d])
            to_joint = None
        bodies.append(Body(joint=joint, type=link["type"], R=_tuple(snap(R)),
                           p=_tuple(snap(p, 1e-15)), axis=(0.0, 0.0, 1.0), pi=_tuple(pi),
                           to_joint=None if to_joint is None else _tuple(to_joint),
                           extras=dict(link.get("extras", {}))))
    return Chain(bodies=tuple(bodies), gravity=tuple(float(g) for g in gravity))


# --- URDF -----------------------------------------------------------------------------------
def _homogeneous(T):
    T = np.eye(4) if T is None else np.asarray(T, float)
    return T[:3, :3], T[:3, 3]


def chain_from_urdf(path, key_file, urdf_file, data: bytes, root: str, tip: str, gravity,
                    lock: dict, joint_names=None) -> Chain:
    """Parse a URDF (the bytes `data` of `urdf_file`, modelgen.urdf) and reduce the root..tip
    path to a Chain (body joint names: `joint_names`, else the URDF's). Raises SpecError
    (naming the URDF file) for unknown root/tip, a kinematic loop, an unsupported joint type
    on the path or a moving joint hanging off the path that is not locked. Links without
    <inertial> are massless (as in Pinocchio and KDL), with a note in `Chain.notes`."""
    from .urdf import URDFValueError, parse

    root_elem = _check_urdf_xml(path, key_file, urdf_file, data)
    try:
        robot = parse(root_elem)
    except URDFValueError as exc:
        raise SpecError(path, key_file, f"{urdf_file.name}: {exc}") from None
    links, joints = robot.link_map, robot.joint_map
    parent_of = {}
    children = {name: [] for name in links}
    for j in joints.values():
        for end in (j.parent, j.child):
            if end not in links:
                raise SpecError(path, key_file, f"{urdf_file.name}: joint {j.name!r} refers to "
                                f"unknown link {end!r}")
        if j.child in parent_of:
            raise SpecError(path, key_file, f"{urdf_file.name}: kinematic loop: link {j.child!r} "
                            f"is the child of joints {parent_of[j.child].name!r} and {j.name!r}")
        parent_of[j.child] = j
        children[j.parent].append(j)
    for key, link in (("model.root", root), ("model.tip", tip)):
        if link not in links:
            raise SpecError(path, key, f"link {link!r} is not in {urdf_file.name} "
                            f"(links: {', '.join(sorted(links))})")
    # the path tip -> root through parent joints (a loop would never reach a root)
    path_joints, link, seen = [], tip, set()
    while link != root:
        if link in seen:
            raise SpecError(path, key_file, f"{urdf_file.name}: kinematic loop through link "
                            f"{link!r}")
        seen.add(link)
        if link not in parent_of:
            raise SpecError(path, "model.tip", f"link {tip!r} is not below root {root!r} in "
                            f"{urdf_file.name}")
        path_joints.append(parent_of[link])
        link = parent_of[link].parent
    path_joints.reverse()
    for key, value in lock.items():
        if value is not None and key not in joints:
            raise SpecError(path, f"model.lock.{key}", f"no joint {key!r} in {urdf_file.name}")
    on_path = {j.name for j in path_joints}
    for j in path_joints:
        if j.type not in ("revolute", "continuous", "prismatic", "fixed"):
            raise SpecError(path, key_file, f"{urdf_file.name}: joint {j.name!r} has type "
                            f"{j.type!r}; supported: revolute, continuous, prismatic, fixed")
        if j.name in lock:
            raise SpecError(path, f"model.lock.{j.name}", "a joint between root and tip cannot "
                            "be locked")

    def subtree_pi(link_name, R, p, visited):
        """Standard parameters (in the frame (R, p) of the attaching body) of a link and
        everything rigidly hanging on it that is not on the path."""
        if link_name in visited:
            raise SpecError(path, key_file, f"{urdf_file.name}: kinematic loop at {link_name!r}")
        visited.add(link_name)
        link = links[link_name]
        total = np.zeros(10)
        if link.inertial is None:
            massless.append(link_name)
            return total + _children_pi(link_name, R, p, visited)
        Ri, pi_ = _homogeneous(link.inertial.origin)
        if link.inertial.mass is None or link.inertial.inertia is None:
            raise SpecError(path, key_file, f"{urdf_file.name}: link {link_name!r}: "
                            "<inertial> needs <mass> and <inertia>")
        mass, inertia = float(link.inertial.mass), np.asarray(link.inertial.inertia, float)
        if not (math.isfinite(mass) and np.all(np.isfinite(inertia))
                and np.all(np.isfinite(pi_))):
            raise SpecError(path, key_file, f"{urdf_file.name}: link {link_name!r}: "
                            "<inertial> has a non-finite value")
        if mass < 0:
            raise SpecError(path, key_file, f"{urdf_file.name}: link {link_name!r}: "
                            f"negative mass {mass}")
        problem = inertial_problem(mass, inertia)
        if problem:
            raise SpecError(path, key_file, f"{urdf_file.name}: link {link_name!r}: inertia "
                            f"{problem}")
        local = pi_from_inertial(mass, pi_, Ri @ inertia @ Ri.T)
        total += transform_pi(local, R, p)
        return total + _children_pi(link_name, R, p, visited)

    def _children_pi(link_name, R, p, visited):
        total = np.zeros(10)
        for j in children[link_name]:
            if j.name in on_path:
                continue
            Rj, pj = _homogeneous(j.origin)
            if j.type != "fixed":
                if j.name not in lock:
                    raise SpecError(path, "model.lock", f"{urdf_file.name}: joint {j.name!r} "
                                    f"({j.type}) hangs off the chain {root!r}..{tip!r}; lock "
                                    f"it (model.lock.{j.name} = position) or choose another tip")
                axis = _unit_axis(path, key_file, urdf_file, j)
                val = float(lock[j.name])
                if j.type == "prismatic":
                    pj = pj + Rj @ (axis * val)
                elif j.type in ("revolute", "continuous"):
                    Rj = Rj @ _rodrigues(axis, val)
                else:
                    raise SpecError(path, f"model.lock.{j.name}", f"cannot lock a {j.type} joint")
            total += subtree_pi(j.child, R @ Rj, R @ pj + p, visited)
        return total

    bodies, massless = [], []
    carry_R, carry_p = np.eye(3), np.zeros(3)   # fixed joints on the path accumulate here
    moving = [j for j in path_joints if j.type != "fixed"]
    if not moving:
        raise SpecError(path, "model.tip", f"no moving joint between {root!r} and {tip!r}")
    if joint_names is not None and len(joint_names) != len(moving):
        raise SpecError(path, "joints", f"{len(joint_names)} joint names given but the chain "
                        f"{root!r}..{tip!r} has {len(moving)} moving joints")
    for j in path_joints:
        Rj, pj = _homogeneous(j.origin)
        R = carry_R @ Rj
        p = carry_R @ pj + carry_p
        if j.type == "fixed":
            carry_R, carry_p = R, p
            continue
        axis = snap(_unit_axis(path, key_file, urdf_file, j))
        # inertia of the child link plus every link rigidly attached to it up to the next
        # moving joint on the path (fixed path joints included)
        pi = np.zeros(10)
        link_name, Rl, pl = j.child, np.eye(3), np.zeros(3)
        while True:
            pi += subtree_pi(link_name, Rl, pl, set())
            nxt = [c for c in children[link_name] if c.name in on_path]
            if not nxt or nxt[0].type != "fixed":
                break
            Rf, pf = _homogeneous(nxt[0].origin)
            Rl, pl = Rl @ Rf, Rl @ pf + pl
            link_name = nxt[0].child
        effort = None
        if j.limit is not None and j.limit.effort is not None and float(j.limit.effort) > 0:
            effort = float(j.limit.effort)
        position_range = None
        if j.type != "continuous" and j.limit is not None and j.limit.lower is not None \
                and j.limit.upper is not None and float(j.limit.lower) < float(j.limit.upper):
            position_range = (float(j.limit.lower), float(j.limit.upper))
        extras = {}
        if j.dynamics is not None:
            extras["fv"] = float(j.dynamics.damping or 0.0)
            extras["fc"] = float(j.dynamics.friction or 0.0)
        name = joint_names[len(bodies)] if joint_names is not None else j.name
        bodies.append(Body(joint=name, type="prismatic" if j.type == "prismatic" else "revolute",
                           R=_tuple(snap(R)), p=_tuple(snap(p, 1e-15)), axis=_tuple(axis),
                           pi=_tuple(pi), extras=extras, effort=effort,
                           position_range=position_range))
        carry_R, carry_p = np.eye(3), np.zeros(3)
    notes = tuple(f"{urdf_file.name}: link {m!r} has no <inertial>: taken as massless"
                  for m in sorted(set(massless)))
    return Chain(bodies=tuple(bodies), gravity=tuple(float(g) for g in gravity), notes=notes)


def _check_urdf_xml(path, key_file, urdf_file, data: bytes):
    """Well-formed XML without a DTD (no entities: no expansion bombs, no external files) with
    a <robot> root whose <link>s and <joint>s have unique names and whose joints name a type,
    a parent and a child link; returns the <robot> element."""
    from lxml import etree

    name = urdf_file.name
    if b"<!DOCTYPE" in data or b"<!ENTITY" in data:
        raise SpecError(path, key_file, f"{name}: a URDF must not contain a DOCTYPE or "
                        "<!ENTITY> declarations (entities are not expanded)")
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False,
                             huge_tree=False)
    try:
        root = etree.fromstring(data, parser)
    except etree.XMLSyntaxError as exc:
        raise SpecError(path, key_file, f"{name}: not well-formed XML: {exc.msg}") from None
    if root.tag != "robot":
        raise SpecError(path, key_file, f"{name}: the root element is <{root.tag}>, expected "
                        "<robot>")
    for tag in ("link", "joint"):
        seen = set()
        for elem in root.findall(tag):
            elem_name = elem.get("name")
            if not elem_name:
                raise SpecError(path, key_file, f"{name}: a <{tag}> (line {elem.sourceline}) "
                                "has no name")
            if elem_name in seen:
                raise SpecError(path, key_file, f"{name}: duplicate {tag} name {elem_name!r}")
            seen.add(elem_name)
            if tag == "joint":
                if not elem.get("type"):
                    raise SpecError(path, key_file, f"{name}: joint {elem_name!r} has no type")
                for end in ("parent", "child"):
                    sub = elem.find(end)
                    if sub is None or not sub.get("link"):
                        raise SpecError(path, key_file, f"{name}: joint {elem_name!r} needs "
                                        f"<{end} link=\"...\"/>")
    return root


def _unit_axis(path, key_file, urdf_file, j):
    """The joint's <axis> (URDF default [1, 0, 0]) normalised; three finite, not all zero."""
    axis = np.asarray(j.axis if j.axis is not None else [1, 0, 0], float).ravel()
    if axis.shape != (3,) or not np.all(np.isfinite(axis)):
        raise SpecError(path, key_file, f"{urdf_file.name}: joint {j.name!r}: <axis xyz> must be "
                        f"three finite numbers, got {axis.tolist()}")
    norm = float(np.linalg.norm(axis))
    if norm < 1e-12:
        raise SpecError(path, key_file, f"{urdf_file.name}: joint {j.name!r} has a zero axis")
    return axis / norm


def _rodrigues(axis, angle):
    K = skew(axis)
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K
