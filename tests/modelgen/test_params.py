"""Parameter modes, DH/MDH conventions, prismatic joints and URDF reduction of the serial
kinds, checked against Pinocchio built independently from the same numbers (or, for the URDF
robot, loaded by Pinocchio from the same file).

Every spec is written into a temporary folder, derived with `modelgen.derive` and evaluated
through `pyadapt.model.RobotModel`. The Pinocchio references are built here from the link
tables (standard DH: joint placement = the previous link's Rz(theta) Tz(d) Tx(a) Rx(alpha),
the link inertia appended at that same transform; modified DH: joint placement
Rx(alpha) Tx(a) Rz(theta) Tz(d), inertia in the joint frame), with rotor inertias as
`model.armature` and viscous / Coulomb friction (which Pinocchio's RNEA does not model) added
analytically: tau = rnea(q, qd, a) + fv qd + fc sign(qd).

1. Parameter modes on a spatial 3R arm (alpha = +-pi/2, non-zero d and theta offsets, off-axis
   centres of mass, full inertia tensors, gravity along -z, rotor inertia + viscous + Coulomb):
   "standard", "base" and a list of slots. M, C (entrywise), G and the inverse dynamics match
   Pinocchio in every mode; for "standard" and "base" Y(q, qd, qd, a) theta = rnea and
   Y(q, qd, v, a) theta = M a + C v + G + friction; p = 13 n, the rank of Pinocchio's stacked
   regressor and the list length; the standard theta_true are Pinocchio's dynamic parameters
   of each link (in the DH link frame) and each standard regressor column is Pinocchio's joint
   torque regressor mapped into the DH link frame; the base grouping map holds column by
   column; in list mode the unlisted quantities are baked in as numbers.
2. The same physical 4R robot as a standard-DH and as a modified-DH table (the MDH table and
   the link inertias re-expressed in the MDH frames are computed from the DH one): both
   models agree with their own Pinocchio build and with each other; equal base counts.
3. A revolute-prismatic-revolute arm (the prismatic variable adds to d), DH and MDH, against
   Pinocchio's JointModelPZ.
4. A URDF robot with a continuous joint, a prismatic joint on a non-coordinate axis, a fixed
   joint with a massive child in the middle of the chain, a massive link hanging off the chain
   and a tool beyond the tip (all merged), against `pin.buildModelFromUrdf` of the same file.
5. The base parameters of robots/arm3.toml: 14 of them, grouped as derived by hand for a
   planar arm with frames at the distal link ends, verified by Pinocchio's regressor (the
   dropped columns are the stated combinations of the kept ones) and by perturbing the link
   data along the null space of the grouping (Pinocchio's torques do not change).

Errors are relative: max |error| / max(1, max |reference|), at seeded random states.
"""
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import modelgen
from conftest import Worst, rel
from pyadapt.model import RobotModel
from pyadapt.paths import REPO_ROOT

ROBOTS = Path(__file__).resolve().parents[2] / "robots"
TOL = 1e-9
STATES = 40
STANDARD = ("m", "mx", "my", "mz", "ixx", "ixy", "iyy", "ixz", "iyz", "izz")
EXTRA_KEYS = {"rotor_inertia": "ia", "viscous": "fv", "coulomb": "fc"}
ALL_EXTRAS = ["rotor_inertia", "viscous", "coulomb"]


# --- helpers ------------------------------------------------------------------------------------
def Rx(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Rz(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation(R):
    return pin.SE3(R, np.zeros(3))


def translation(x, y, z):
    return pin.SE3(np.eye(3), np.array([x, y, z], float))


def dh_placement(link):
    """Standard DH: Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    return (rotation(Rz(link["theta"])) * translation(0, 0, link["d"])
            * translation(link["a"], 0, 0) * rotation(Rx(link["alpha"])))


def mdh_placement(link):
    """Modified DH (Craig): Rx(alpha) Tx(a) Rz(theta) Tz(d)."""
    return (rotation(Rx(link["alpha"])) * translation(link["a"], 0, 0)
            * rotation(Rz(link["theta"])) * translation(0, 0, link["d"]))


def inertia_matrix(i6):
    ixx, iyy, izz, ixy, ixz, iyz = i6
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def link_inertia(link):
    return pin.Inertia(link["mass"], np.array(link["com"], float),
                       inertia_matrix(link["inertia"]))


def dh_to_mdh(links):
    """The modified-DH table of the robot of a standard-DH table. MDH frame i is DH frame i-1
    moved by Rz(theta_i) Tz(d_i) (and the joint motion), so row i takes a, alpha of DH row
    i-1 and d, theta of DH row i; DH frame i is MDH frame i moved by Tx(a_i) Rx(alpha_i),
    which re-expresses link i's centre of mass and inertia."""
    out = []
    for i, link in enumerate(links):
        prev = links[i - 1] if i else {"a": 0.0, "alpha": 0.0}
        R, p = Rx(link["alpha"]), np.array([link["a"], 0.0, 0.0])
        Ic = R @ inertia_matrix(link["inertia"]) @ R.T
        new = dict(link, a=prev["a"], alpha=prev["alpha"],
                   com=list(R @ np.array(link["com"], float) + p),
                   inertia=[Ic[0, 0], Ic[1, 1], Ic[2, 2], Ic[0, 1], Ic[0, 2], Ic[1, 2]])
        out.append(new)
    return out


def toml_value(v):
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(float(v))


def serial_spec_text(name, links, convention="dh", parameters="standard", extras=ALL_EXTRAS,
                     gravity=(0.0, 0.0, -9.81)):
    lines = [f'name = "{name}"', "joints = " + toml_value([f"q{i + 1}" for i in
                                                          range(len(links))]),
             "", "[model]", 'kind = "serial"', f'convention = "{convention}"',
             f"gravity = {toml_value(list(gravity))}",
             f"parameters = {toml_value(parameters)}", f"extras = {toml_value(list(extras))}"]
    for link in links:
        lines += ["", "[[model.links]]", f'type = "{link.get("type", "revolute")}"']
        for key in ("a", "alpha", "d", "theta", "mass", "com", "inertia", *EXTRA_KEYS):
            if key in link:
                lines.append(f"{key} = {toml_value(link[key])}")
    return "\n".join(lines) + "\n"


def write(tmp, filename, text):
    path = Path(tmp) / filename
    path.write_text(text)
    return path


def robot_model(path):
    return RobotModel(modelgen.derive(modelgen.load_spec(path)))


class PinSerial:
    """Pinocchio build of a DH/MDH table (plus analytic friction) and its reference terms."""

    def __init__(self, links, convention, gravity=(0.0, 0.0, -9.81), model=None,
                 fv=None, fc=None):
        if model is None:
            model = pin.Model()
            parent, placement = 0, pin.SE3.Identity()
            for i, link in enumerate(links):
                joint = (pin.JointModelPZ() if link.get("type") == "prismatic"
                         else pin.JointModelRZ())
                if convention == "dh":
                    jid = model.addJoint(parent, joint, placement, f"q{i + 1}")
                    placement = dh_placement(link)
                    body = placement       # link data are given in DH frame i
                else:
                    jid = model.addJoint(parent, joint, mdh_placement(link), f"q{i + 1}")
                    body = pin.SE3.Identity()
                model.appendBodyToJoint(jid, link_inertia(link), body)
                parent = jid
            model.armature = np.array([link.get("rotor_inertia", 0.0) for link in links])
            fv = [link.get("viscous", 0.0) for link in links]
            fc = [link.get("coulomb", 0.0) for link in links]
        model.gravity = pin.Motion(np.array(gravity, float), np.zeros(3))
        self.model, self.data = model, model.createData()
        self.n = model.nv
        self.fv, self.fc = np.array(fv, float), np.array(fc, float)

    def config(self, q):
        """Pinocchio configuration of the joint angles/displacements q (continuous joints
        are stored as cos, sin)."""
        out = np.empty(self.model.nq)
        for k in range(1, self.model.njoints):
            j = self.model.joints[k]
            if j.nq == 2:
                out[j.idx_q:j.idx_q + 2] = math.cos(q[j.idx_v]), math.sin(q[j.idx_v])
            else:
                out[j.idx_q] = q[j.idx_v]
        return out

    def friction(self, qd):
        return self.fv * qd + self.fc * np.sign(qd)

    def M(self, q):
        M = pin.crba(self.model, self.data, self.config(q))
        return np.triu(M) + np.triu(M, 1).T

    def C(self, q, qd):
        return pin.computeCoriolisMatrix(self.model, self.data, self.config(q), qd).copy()

    def G(self, q):
        return pin.computeGeneralizedGravity(self.model, self.data, self.config(q)).copy()

    def tau(self, q, qd, a):
        return pin.rnea(self.model, self.data, self.config(q), qd, a) + self.friction(qd)

    def W(self, q, qd, a, extras):
        """Joint torque regressor (10 joint-frame parameters per body) with the extra columns
        interleaved per joint like modelgen's standard slots."""
        W = pin.computeJointTorqueRegressor(self.model, self.data, self.config(q), qd, a)
        cols = {"ia": a, "fv": qd, "fc": np.sign(qd)}
        blocks = []
        for i in range(self.n):
            blocks.append(W[:, 10 * i:10 * i + 10])
            for e in extras:
                col = np.zeros((self.n, 1))
                col[i, 0] = cols[e][i]
                blocks.append(col)
        return np.hstack(blocks)

    def pi(self, i):
        return self.model.inertias[i + 1].toDynamicParameters()


def states(n, count=STATES, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (rng.uniform(-np.pi, np.pi, n), rng.normal(0, 2, n), rng.normal(0, 2, n),
               rng.normal(0, 5, n))


def compare_dynamics(worst, m, ref, seed, regressor=True, count=STATES):
    """M, C, G, inverse dynamics (and the regressor forms) of a RobotModel against a
    PinSerial reference at seeded random states."""
    th = m.theta_true
    for q, qd, v, a in states(m.n, count, seed):
        M, C, G, f = ref.M(q), ref.C(q, qd), ref.G(q), ref.friction(qd)
        tau = ref.tau(q, qd, a)
        worst("M", m.mass_matrix(q, th), M)
        worst("C", m.coriolis_matrix(q, qd, th), C)
        worst("G", m.gravity(q, th), G)
        worst("friction", m.friction(qd, th), f)
        worst("inverse dynamics", m.inverse_dynamics(q, qd, a), tau)
        if regressor:
            worst("Y(q, qd, qd, a) theta", m.regressor(q, qd, qd, a) @ th, tau)
            worst("Y(q, qd, v, a) theta", m.regressor(q, qd, v, a) @ th, M @ a + C @ v + G + f)


def joint_frame_map(placement, pi0):
    """The 10x10 linear map of a body's dynamic parameters from its own frame into the frame
    where it sits at `placement`, by Pinocchio's SE3.act on Inertia (exact: the map is linear,
    evaluated as differences around a physical pi0)."""
    def act(pi):
        return placement.act(pin.Inertia.FromDynamicParameters(pi)).toDynamicParameters()
    base = act(pi0)
    return np.column_stack([act(pi0 + e) - base for e in np.eye(10)])


def dh_link_regressor(ref, links, q, qd, a, extras):
    """Pinocchio's regressor with the columns of standard-DH link-frame parameters: each
    body's 10 joint-frame columns times the map link frame -> joint frame."""
    W = ref.W(q, qd, a, extras)
    k = 10 + len(extras)
    out = W.copy()
    for i, link in enumerate(links):
        T = joint_frame_map(dh_placement(link), link_inertia(link).toDynamicParameters())
        out[:, k * i:k * i + 10] = W[:, k * i:k * i + 10] @ T
    return out


def slot_names(n, extras):
    return [f"q{i + 1}_{s}" for i in range(n) for s in STANDARD + tuple(extras)]


def group_matrix(pset, names):
    """K with theta_base = K @ standard slots (rows: base parameters, columns: `names`)."""
    index = {nm: j for j, nm in enumerate(names)}
    K = np.zeros((len(pset.groups), len(names)))
    for r, terms in enumerate(pset.groups):
        for c, slot in terms:
            K[r, index[slot]] += c
    return K


def pin_rank(W):
    """Numeric rank of a stacked regressor: zero columns dropped, columns normalised."""
    norms = np.linalg.norm(W, axis=0)
    W = W[:, norms > 1e-12 * norms.max()]
    s = np.linalg.svd(W / np.linalg.norm(W, axis=0), compute_uv=False)
    rank = int(np.sum(s > 1e-8 * s[0]))
    if rank < len(s):
        assert s[rank] < 1e-12 * s[0], f"no clear rank gap: {s[rank - 1]:.2e}, {s[rank]:.2e}"
    return rank


# --- 1. parameter modes on a spatial 3R arm ---------------------------------------------------
SPATIAL = [
    dict(a=0.10, alpha=math.pi / 2, d=0.30, theta=0.20, mass=3.0, com=[-0.05, 0.02, 0.10],
         inertia=[0.030, 0.025, 0.020, 0.002, -0.001, 0.0015], rotor_inertia=0.05,
         viscous=0.20, coulomb=0.30),
    dict(a=0.40, alpha=0.0, d=0.05, theta=-0.30, mass=2.0, com=[-0.20, 0.01, -0.02],
         inertia=[0.005, 0.030, 0.028, 0.001, 0.0005, -0.0008], rotor_inertia=0.03,
         viscous=0.15, coulomb=0.20),
    dict(a=0.30, alpha=-math.pi / 2, d=0.02, theta=0.10, mass=1.0, com=[-0.10, 0.015, 0.03],
         inertia=[0.002, 0.010, 0.009, -0.0004, 0.0003, 0.0002], rotor_inertia=0.01,
         viscous=0.10, coulomb=0.10),
]
LISTED = ["q3_m", "q3_mx", "q2_izz", "q1_fv"]
MODES = {"standard": "standard", "base": "base", "list": LISTED}
EX = ("ia", "fv", "fc")


@pytest.fixture(scope="module")
def spatial(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("spatial")
    models = {mode: robot_model(write(tmp, f"{mode}.toml",
                                      serial_spec_text("spatial3", SPATIAL, parameters=value)))
              for mode, value in MODES.items()}
    return models, PinSerial(SPATIAL, "dh"), tmp


@pytest.mark.parametrize("mode", list(MODES))
def test_modes_match_pinocchio(spatial, mode):
    models, ref, _ = spatial
    m = models[mode]
    worst = Worst(f"spatial3 {mode}")
    compare_dynamics(worst, m, ref, seed=11, regressor=mode != "list")
    worst.verify()


def test_modes_agree_with_each_other(spatial):
    models, _, _ = spatial
    worst = Worst("spatial3 modes")
    s, b, lst = models["standard"], models["base"], models["list"]
    for q, qd, v, a in states(3, seed=12):
        tau = s.regressor(q, qd, qd, a) @ s.theta_true
        worst("base Y theta vs standard Y theta", b.regressor(q, qd, qd, a) @ b.theta_true, tau)
        worst("base inverse dynamics", b.inverse_dynamics(q, qd, a), tau)
        worst("list inverse dynamics", lst.inverse_dynamics(q, qd, a), tau)
        worst("standard inverse dynamics", s.inverse_dynamics(q, qd, a), tau)
        for name, other in (("base", b), ("list", lst)):
            worst(f"{name} M", other.mass_matrix(q, other.theta_true),
                  s.mass_matrix(q, s.theta_true))
            worst(f"{name} C", other.coriolis_matrix(q, qd, other.theta_true),
                  s.coriolis_matrix(q, qd, s.theta_true))
    worst.verify()


def test_parameter_counts(spatial):
    models, ref, _ = spatial
    n = 3
    assert models["standard"].p == 10 * n + 3 * n
    assert models["standard"].parameter_names == slot_names(n, EX)
    assert models["list"].p == len(LISTED)
    assert models["list"].parameter_names == LISTED
    # base: the rank of Pinocchio's stacked standard regressor (with the extra columns)
    W = np.vstack([ref.W(q, qd, a, EX) for q, qd, _, a in states(n, seed=13)])
    rank = pin_rank(W)
    ps = models["base"].spec.parameter_set
    assert models["base"].p == rank == ps.rank["base"], (models["base"].p, rank)
    grouped = [nm for nm, terms in zip(ps.names, ps.groups) if len(terms) > 1]
    assert all(nm.endswith("_r") for nm in grouped) and grouped
    assert all(not nm.endswith("_r") for nm, terms in zip(ps.names, ps.groups)
               if len(terms) == 1)


def test_standard_theta_is_pinocchio_dynamic_parameters(spatial):
    """theta_true of standard mode, per link, is Pinocchio's dynamic parameter vector of the
    link's inertia in the DH link frame, followed by ia, fv, fc; moved into the joint frame
    by Pinocchio it is the body inertia Pinocchio uses."""
    models, ref, _ = spatial
    th = models["standard"].theta_true.reshape(3, 13)
    worst = Worst("spatial3 standard theta")
    for i, link in enumerate(SPATIAL):
        pi = link_inertia(link).toDynamicParameters()
        worst("pi (DH link frame)", th[i, :10], pi)
        worst("extras", th[i, 10:], [link["rotor_inertia"], link["viscous"], link["coulomb"]])
        T = joint_frame_map(dh_placement(link), pi)
        worst("pi moved to the joint frame", T @ th[i, :10], ref.pi(i))
    worst.verify()


def test_standard_regressor_columns(spatial):
    """Every standard regressor column is Pinocchio's regressor column of that slot (joint
    frame columns mapped to the DH link frame; friction / rotor columns analytic)."""
    models, ref, _ = spatial
    m = models["standard"]
    worst = Worst("spatial3 standard columns")
    for q, qd, _, a in states(3, seed=14):
        worst("Y columns", m.regressor(q, qd, qd, a), dh_link_regressor(ref, SPATIAL, q, qd, a,
                                                                         EX))
    worst.verify()


def test_base_grouping_holds_column_by_column(spatial):
    """With the link-frame columns W of Pinocchio, W = W_kept K for the stated groups K:
    every dropped column is the stated combination of the kept ones (zero if ungrouped), so
    tau = W pi = W_kept (K pi) for any standard pi."""
    models, ref, _ = spatial
    b = models["base"]
    ps = b.spec.parameter_set
    names = slot_names(3, EX)
    K = group_matrix(ps, names)
    kept = [names.index(terms[0][1]) for terms in ps.groups]
    worst = Worst("spatial3 base grouping")
    Ws = []
    for q, qd, _, a in states(3, seed=15):
        W = dh_link_regressor(ref, SPATIAL, q, qd, a, EX)
        Ws.append(W)
        worst("W = W_kept K", W[:, kept] @ K, W)
        worst("base regressor = W_kept", b.regressor(q, qd, qd, a), W[:, kept])
    worst("theta_base = K pi_true", K @ models["standard"].theta_true, b.theta_true)
    worst.verify()
    # the kept columns are independent (they are a basis)
    Wk = np.vstack(Ws)[:, kept]
    s = np.linalg.svd(Wk / np.linalg.norm(Wk, axis=0), compute_uv=False)
    assert s[-1] > 1e-6 * s[0]


def test_list_mode_regressor_is_the_derivative(spatial):
    """In list mode the dynamics are affine in theta: the regressor columns are the standard
    columns of the listed slots and Y theta + tau(theta = 0) is the inverse dynamics."""
    models, ref, _ = spatial
    s, lst = models["standard"], models["list"]
    cols = [s.parameter_names.index(nm) for nm in LISTED]
    worst = Worst("spatial3 list")
    zero = np.zeros(lst.p)
    for q, qd, v, a in states(3, seed=16):
        worst("Y columns", lst.regressor(q, qd, v, a), s.regressor(q, qd, v, a)[:, cols])
        known = lst.inverse_dynamics(q, qd, a, zero)
        worst("Y theta + tau(theta=0)", lst.regressor(q, qd, qd, a) @ lst.theta_true + known,
              ref.tau(q, qd, a))
    worst.verify()
    assert np.allclose(lst.theta_true, [SPATIAL[2]["mass"],
                                        SPATIAL[2]["mass"] * SPATIAL[2]["com"][0],
                                        s.theta_true[s.parameter_names.index("q2_izz")],
                                        SPATIAL[0]["viscous"]], rtol=1e-12, atol=0)


def test_list_mode_regressor_plus_offset_is_inverse_dynamics(spatial):
    """List mode: the unlisted quantities are numbers; their torque is the regressor offset,
    Y theta + tau0 = M a + C v + G + friction (tau0 is zero in the other modes)."""
    models, ref, _ = spatial
    lst = models["list"]
    worst = Worst("spatial3 list Y theta + tau0")
    for q, qd, v, a in states(3, seed=17):
        worst("Y(q, qd, qd, a) theta + tau0", lst.regressor(q, qd, qd, a) @ lst.theta_true
              + lst.regressor_offset(q, qd, qd, a), ref.tau(q, qd, a))
        rhs = (lst.mass_matrix(q, lst.theta_true) @ a + lst.coriolis_matrix(q, qd, lst.theta_true)
               @ v + lst.gravity(q, lst.theta_true) + lst.friction(qd, lst.theta_true))
        worst("Y(q, qd, v, a) theta + tau0", lst.regressor(q, qd, v, a) @ lst.theta_true
              + lst.regressor_offset(q, qd, v, a), rhs)
        for mode in ("standard", "base"):
            assert not np.any(models[mode].regressor_offset(q, qd, v, a))
    worst.verify()


def test_list_mode_bakes_in_unlisted_quantities(spatial):
    """Changing unlisted link quantities (link 1's mass and centre of mass, link 2's centre of
    mass along z and its ixx, ixy: none enters a listed slot) changes the model, which then
    matches Pinocchio of the changed robot; theta keeps only the listed slots, unchanged."""
    models, _, tmp = spatial
    old = models["list"]
    links = [dict(link) for link in SPATIAL]
    links[0].update(mass=3.6, com=[0.02, -0.04, 0.15])
    links[1].update(com=[-0.20, 0.01, 0.06],
                    inertia=[0.009, 0.030, 0.028, -0.002, 0.0005, -0.0008])
    new = robot_model(write(tmp, "list_changed.toml",
                            serial_spec_text("spatial3b", links, parameters=LISTED)))
    assert new.parameter_names == LISTED and new.p == len(LISTED)
    np.testing.assert_array_equal(new.theta_true, old.theta_true)
    ref = PinSerial(links, "dh")
    worst = Worst("spatial3 list changed")
    change = 0.0
    for q, qd, v, a in states(3, seed=18):
        tau_new = new.inverse_dynamics(q, qd, a)
        change = max(change, rel(tau_new, old.inverse_dynamics(q, qd, a)))
        # the columns depend on the kinematics only, not on the (changed) link data
        worst("Y columns", new.regressor(q, qd, v, a), old.regressor(q, qd, v, a))
    compare_dynamics(worst, new, ref, seed=19, regressor=False)
    worst.verify()
    assert change > 1e-2, f"the changed link 2 did not change the model ({change:.1e})"


# --- 2. the same robot in standard and modified DH ------------------------------------------
ARM4 = [
    dict(a=0.05, alpha=-math.pi / 2, d=0.35, theta=0.10, mass=4.0, com=[0.01, 0.12, -0.02],
         inertia=[0.040, 0.030, 0.035, 0.003, -0.002, 0.004], rotor_inertia=0.08,
         viscous=0.30, coulomb=0.25),
    dict(a=0.45, alpha=0.0, d=-0.08, theta=-math.pi / 2 + 0.2, mass=2.5,
         com=[-0.22, 0.02, 0.03], inertia=[0.006, 0.045, 0.042, -0.002, 0.001, 0.0005],
         rotor_inertia=0.04, viscous=0.20, coulomb=0.15),
    dict(a=0.02, alpha=math.pi / 2, d=0.04, theta=0.3, mass=1.5, com=[0.01, -0.03, 0.08],
         inertia=[0.012, 0.011, 0.004, 0.0006, -0.0007, 0.0009], rotor_inertia=0.02,
         viscous=0.10, coulomb=0.10),
    dict(a=0.0, alpha=-math.pi / 2, d=0.30, theta=-0.4, mass=0.9, com=[0.005, 0.04, -0.01],
         inertia=[0.004, 0.005, 0.003, -0.0003, 0.0002, 0.0004], rotor_inertia=0.01,
         viscous=0.05, coulomb=0.08),
]


@pytest.fixture(scope="module")
def arm4(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("arm4")
    mdh = dh_to_mdh(ARM4)
    texts = {"dh": serial_spec_text("arm4", ARM4, "dh"),
             "mdh": serial_spec_text("arm4m", mdh, "mdh")}
    models = {c: robot_model(write(tmp, f"{c}.toml", t)) for c, t in texts.items()}
    refs = {"dh": PinSerial(ARM4, "dh"), "mdh": PinSerial(mdh, "mdh")}
    return models, refs, texts, tmp


@pytest.mark.parametrize("convention", ["dh", "mdh"])
def test_convention_matches_its_pinocchio_build(arm4, convention):
    models, refs, _, _ = arm4
    worst = Worst(f"arm4 {convention}")
    compare_dynamics(worst, models[convention], refs[convention], seed=21)
    worst.verify()


def test_dh_and_mdh_describe_the_same_robot(arm4):
    models, refs, _, _ = arm4
    dh, mdh = models["dh"], models["mdh"]
    worst = Worst("arm4 dh vs mdh")
    for q, qd, v, a in states(4, seed=22):
        # the two Pinocchio builds are one robot (checks the conversion of the table)
        worst("pinocchio dh vs mdh M", refs["mdh"].M(q), refs["dh"].M(q))
        worst("pinocchio dh vs mdh tau", refs["mdh"].tau(q, qd, a), refs["dh"].tau(q, qd, a))
        worst("M", mdh.mass_matrix(q, mdh.theta_true), dh.mass_matrix(q, dh.theta_true))
        worst("C", mdh.coriolis_matrix(q, qd, mdh.theta_true),
              dh.coriolis_matrix(q, qd, dh.theta_true))
        worst("G", mdh.gravity(q, mdh.theta_true), dh.gravity(q, dh.theta_true))
        worst("Y theta", mdh.regressor(q, qd, v, a) @ mdh.theta_true,
              dh.regressor(q, qd, v, a) @ dh.theta_true)
    worst.verify()
    # MDH: the frame of body i is the joint frame, so theta_true is Pinocchio's inertia
    th = mdh.theta_true.reshape(4, 13)
    for i in range(4):
        assert rel(th[i, :10], refs["mdh"].pi(i)) < TOL


def test_dh_and_mdh_have_the_same_base_count(arm4):
    _, refs, texts, tmp = arm4
    counts = {}
    for c, text in texts.items():
        path = write(tmp, f"{c}_base.toml", text.replace('parameters = "standard"',
                                                         'parameters = "base"'))
        counts[c] = modelgen.load_spec(path).parameter_set.rank["base"]
    W = np.vstack([refs["dh"].W(q, qd, a, EX) for q, qd, _, a in states(4, seed=23)])
    assert counts["dh"] == counts["mdh"] == pin_rank(W), counts


# --- 3. a prismatic joint -----------------------------------------------------------------------
RPR = [
    dict(a=0.0, alpha=-1.0, d=0.40, theta=0.25, mass=3.0, com=[0.02, 0.10, -0.03],
         inertia=[0.030, 0.020, 0.025, 0.002, 0.001, -0.003], rotor_inertia=0.05,
         viscous=0.20, coulomb=0.20),
    dict(type="prismatic", a=0.05, alpha=math.pi / 2, d=0.30, theta=-0.5, mass=2.0,
         com=[0.01, -0.02, -0.15], inertia=[0.020, 0.021, 0.004, -0.001, 0.0015, 0.001],
         rotor_inertia=0.5, viscous=1.5, coulomb=0.8),
    dict(a=0.25, alpha=0.0, d=0.06, theta=0.4, mass=1.0, com=[-0.12, 0.01, 0.02],
         inertia=[0.001, 0.006, 0.0055, 0.0002, -0.0001, 0.0003], rotor_inertia=0.01,
         viscous=0.05, coulomb=0.05),
]


@pytest.mark.parametrize("convention", ["dh", "mdh"])
def test_prismatic_joint_matches_pinocchio(tmp_path, convention):
    links = RPR if convention == "dh" else dh_to_mdh(RPR)
    m = robot_model(write(tmp_path, "rpr.toml", serial_spec_text("rpr", links, convention)))
    ref = PinSerial(links, convention)
    assert isinstance(ref.model.joints[2].extract(), pin.JointModelPZ)
    worst = Worst(f"rpr {convention}")
    compare_dynamics(worst, m, ref, seed=31)
    # by hand: the prismatic joint carries links 2 and 3 along its axis z_1, which makes the
    # angle alpha_1 with the vertical whatever q is: M_22 = m2 + m3 + ia2 and
    # G_2 = -(m2 + m3) g . z_1 = (m2 + m3) 9.81 cos(alpha_1)
    carried = RPR[1]["mass"] + RPR[2]["mass"]
    for q, _, _, _ in states(3, count=10, seed=33):
        worst("M_22 by hand", m.mass_matrix(q, m.theta_true)[1, 1],
              carried + RPR[1]["rotor_inertia"])
        worst("G_2 by hand", m.gravity(q, m.theta_true)[1],
              carried * 9.81 * math.cos(RPR[0]["alpha"]))
    worst.verify()
    if convention == "mdh":
        th = m.theta_true.reshape(3, 13)
        for i in range(3):
            assert rel(th[i, :10], ref.pi(i)) < TOL


def test_prismatic_dh_and_mdh_agree(tmp_path):
    dh = robot_model(write(tmp_path, "dh.toml", serial_spec_text("rpr", RPR, "dh")))
    mdh = robot_model(write(tmp_path, "mdh.toml", serial_spec_text("rprm", dh_to_mdh(RPR),
                                                                   "mdh")))
    worst = Worst("rpr dh vs mdh")
    for q, qd, v, a in states(3, seed=32):
        worst("inverse dynamics", mdh.inverse_dynamics(q, qd, a), dh.inverse_dynamics(q, qd, a))
        worst("C", mdh.coriolis_matrix(q, qd, mdh.theta_true),
              dh.coriolis_matrix(q, qd, dh.theta_true))
    worst.verify()


# --- 4. URDF: continuous, prismatic on a skew axis, fixed joints merged -----------------------
def urdf_inertial(mass, xyz, rpy, ixx, ixy, ixz, iyy, iyz, izz):
    return (f'<inertial><origin xyz="{xyz}" rpy="{rpy}"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" '
            f'izz="{izz}"/></inertial>')


def urdf_joint(name, kind, parent, child, xyz, rpy, axis=None, damping=None, friction=None):
    out = (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
           f'<child link="{child}"/><origin xyz="{xyz}" rpy="{rpy}"/>')
    if axis is not None:
        out += f'<axis xyz="{axis}"/>'
    if kind in ("revolute", "prismatic"):
        out += '<limit lower="-2" upper="2" effort="50" velocity="3"/>'
    if damping is not None:
        out += f'<dynamics damping="{damping}" friction="{friction}"/>'
    return out + "</joint>"


URDF = "\n".join([
    '<?xml version="1.0"?>', '<robot name="mixed">',
    '<link name="base_link">' + urdf_inertial(5.0, "0 0 0.05", "0 0 0", 0.1, 0, 0, 0.1, 0, 0.1)
    + "</link>",
    '<link name="link1">' + urdf_inertial(2.5, "0.02 -0.01 0.12", "0.1 -0.2 0.3",
                                          0.030, 0.002, -0.001, 0.025, 0.0015, 0.018) + "</link>",
    '<link name="sensor">' + urdf_inertial(0.4, "0.01 0.02 0.0", "0.5 0 -0.2",
                                           0.002, 0.0001, 0.0, 0.003, -0.0002, 0.0025)
    + "</link>",
    '<link name="link2">' + urdf_inertial(1.6, "-0.03 0.02 0.15", "0 0.3 0",
                                          0.020, -0.001, 0.0005, 0.022, 0.0008, 0.005) + "</link>",
    '<link name="link2b">' + urdf_inertial(0.8, "0.04 0 0.02", "0.2 0.1 0",
                                           0.004, 0.0002, -0.0003, 0.003, 0.0001, 0.0035)
    + "</link>",
    '<link name="link3">' + urdf_inertial(1.1, "0.12 0.01 -0.02", "0 0 0.4",
                                          0.003, 0.0004, 0.0002, 0.011, -0.0003, 0.010) + "</link>",
    '<link name="link4">' + urdf_inertial(0.6, "0.0 0.03 0.05", "-0.3 0 0.1",
                                          0.0015, -0.0001, 0.0002, 0.0018, 0.0001, 0.0012)
    + "</link>",
    '<link name="tool">' + urdf_inertial(0.3, "0 0 0.04", "0 0 0",
                                         0.0005, 0, 0, 0.0005, 0, 0.0003) + "</link>",
    urdf_joint("j1", "continuous", "base_link", "link1", "0 0 0.2", "0 0 0.3", "0 0 1",
               0.2, 0.1),
    urdf_joint("sensor_mount", "fixed", "link1", "sensor", "0.05 0.1 0.02", "0.2 -0.1 0.4"),
    urdf_joint("j2", "prismatic", "link1", "link2", "0.1 0 0.3", "0.3 0.2 -0.1", "0.6 0 0.8",
               0.5, 0.3),
    urdf_joint("mid_fixed", "fixed", "link2", "link2b", "0 0.05 0.25", "0.1 0 0.5"),
    urdf_joint("j3", "revolute", "link2b", "link3", "0.2 0 0.1", "0 0.4 0", "0 1 0", 0.1, 0.05),
    urdf_joint("j4", "continuous", "link3", "link4", "0.3 0.02 0", "0.2 0 -0.3",
               "0.48 0.6 0.64", 0.05, 0.02),
    urdf_joint("tool_mount", "fixed", "link4", "tool", "0 0 0.1", "0 0.1 0"),
    "</robot>", ""])


@pytest.fixture(scope="module")
def urdf_robot(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("urdf")
    write(tmp, "mixed.urdf", URDF)
    text = ('name = "mixed"\n[model]\nkind = "urdf"\nfile = "mixed.urdf"\nroot = "base_link"\n'
            'tip = "link4"\ngravity = [0.0, 0.0, -9.81]\nparameters = "standard"\n'
            'extras = ["viscous", "coulomb"]\n')
    m = robot_model(write(tmp, "mixed.toml", text))
    model = pin.buildModelFromUrdf(str(tmp / "mixed.urdf"))
    ref = PinSerial(None, None, model=model, fv=[0.2, 0.5, 0.1, 0.05], fc=[0.1, 0.3, 0.05, 0.02])
    return m, ref, text, tmp


def test_urdf_structure(urdf_robot):
    m, ref, _, _ = urdf_robot
    model = ref.model
    assert m.joints == ["j1", "j2", "j3", "j4"]
    assert [model.names[i] for i in range(1, model.njoints)] == m.joints
    assert model.nv == 4 and model.nq == 6          # j1 and j4 are continuous (cos, sin)
    shortnames = [model.joints[i].shortname() for i in range(1, model.njoints)]
    assert "Unaligned" in shortnames[1] and "Prismatic" in shortnames[1], shortnames
    assert shortnames[0] == "JointModelRUBZ", shortnames               # continuous about z
    assert shortnames[3] == "JointModelRevoluteUnboundedUnaligned", shortnames
    # every massive link is somewhere: total mass of the moving bodies
    th = m.theta_true.reshape(4, 12)
    assert abs(th[:, 0].sum() - (2.5 + 0.4 + 1.6 + 0.8 + 1.1 + 0.6 + 0.3)) < 1e-12
    assert abs(th[1, 0] - (1.6 + 0.8)) < 1e-12        # link2 + link2b (fixed, mid-chain)
    assert abs(th[0, 0] - (2.5 + 0.4)) < 1e-12        # link1 + sensor (hanging off)
    assert abs(th[3, 0] - (0.6 + 0.3)) < 1e-12        # link4 + tool (beyond the tip)


def test_urdf_matches_pinocchio(urdf_robot):
    m, ref, _, _ = urdf_robot
    worst = Worst("urdf mixed")
    compare_dynamics(worst, m, ref, seed=41)
    th = m.theta_true.reshape(4, 12)
    for i in range(4):
        worst("pi (merged, joint frame)", th[i, :10], ref.pi(i))
        worst("friction (from <dynamics>)", th[i, 10:], [ref.fv[i], ref.fc[i]])
    for q, qd, _, a in states(4, seed=42):
        worst("Y columns", m.regressor(q, qd, qd, a), ref.W(q, qd, a, ("fv", "fc")))
    worst.verify()


def test_urdf_base_count(urdf_robot):
    _, ref, text, tmp = urdf_robot
    path = write(tmp, "mixed_base.toml", text.replace('"standard"', '"base"'))
    spec = modelgen.load_spec(path)
    W = np.vstack([ref.W(q, qd, a, ("fv", "fc")) for q, qd, _, a in states(4, seed=43)])
    assert spec.parameter_set.rank["base"] == len(spec.parameters) == pin_rank(W)


# --- 5. the base parameters of arm3 -----------------------------------------------------------
@pytest.fixture(scope="module")
def arm3():
    import tomllib

    toml = tomllib.loads((ROBOTS / "arm3.toml").read_text())["model"]
    links = [dict(a=link.get("a", 0.0), alpha=link.get("alpha", 0.0), d=link.get("d", 0.0),
                  theta=link.get("theta", 0.0), mass=link["mass"], com=link["com"],
                  inertia=link["inertia"], rotor_inertia=link.get("rotor_inertia", 0.0),
                  viscous=link.get("viscous", 0.0), coulomb=link.get("coulomb", 0.0))
             for link in toml["links"]]
    assert toml["convention"] == "dh" and toml["extras"] == ["rotor_inertia", "viscous"]
    assert all(link["alpha"] == link["d"] == link["theta"] == 0.0 for link in links)
    spec = modelgen.load_spec(ROBOTS / "arm3.toml")
    return spec, links, PinSerial(links, "dh", gravity=toml["gravity"])


def expected_arm3_groups(links):
    """Planar nR arm, standard DH (frame i at the distal end of link i, a_i from joint i to
    it). In joint frame i the textbook base parameters are ZZR_i = ZZ_i + a_i^2 sum_{j>i} m_j,
    MXR_i = MX_i + a_i sum_{j>i} m_j, MY_i (and ia_1 joins ZZ_1: both columns are qdd_1). With
    MX_i = mx_i + a_i m_i, ZZ_i = izz_i + 2 a_i mx_i + a_i^2 m_i (parallel axes from the DH
    frame) and the DH-frame columns W_izz = W_ZZ, W_mx = W_MX + 2 a_i W_ZZ, the torque
    W_ZZ ZZR + W_MX MXR becomes W_izz (izz_i - a_i^2 S_i) + W_mx (mx_i + a_i S_i) with
    S_i = sum_{j>=i} m_j."""
    n = len(links)
    out = {}
    for i, link in enumerate(links):
        j, a = f"q{i + 1}", link["a"]
        masses = [f"q{k + 1}_m" for k in range(i, n)]
        out[f"{j}_mx_r"] = {f"{j}_mx": 1.0, **{mk: a for mk in masses}}
        out[f"{j}_my"] = {f"{j}_my": 1.0}
        izz = {f"{j}_izz": 1.0, **{mk: -a * a for mk in masses}}
        if i == 0:
            izz[f"{j}_ia"] = 1.0
        out[f"{j}_izz_r"] = izz
        if i > 0:
            out[f"{j}_ia"] = {f"{j}_ia": 1.0}
        out[f"{j}_fv"] = {f"{j}_fv": 1.0}
    return out


def test_arm3_base_groups_match_the_hand_derivation(arm3):
    spec, links, _ = arm3
    ps = spec.parameter_set
    assert ps.mode == "base" and len(spec.parameters) == 14 == ps.rank["base"]
    expected = expected_arm3_groups(links)
    got = {nm: {slot: c for c, slot in terms} for nm, terms in zip(ps.names, ps.groups)}
    assert set(got) == set(expected), sorted(set(got) ^ set(expected))
    for nm, terms in expected.items():
        assert set(got[nm]) == set(terms), (nm, got[nm], terms)
        for slot, c in terms.items():
            assert abs(got[nm][slot] - c) <= 1e-12 * max(1.0, abs(c)), (nm, slot, got[nm][slot], c)
    # true values by hand from the link table
    values = {}
    for i, link in enumerate(links):
        j = f"q{i + 1}"
        Ic = inertia_matrix(link["inertia"])
        c = np.array(link["com"], float)
        izz_o = Ic[2, 2] + link["mass"] * (c[0] ** 2 + c[1] ** 2)   # about the frame origin
        values.update({f"{j}_m": link["mass"], f"{j}_mx": link["mass"] * c[0],
                       f"{j}_my": link["mass"] * c[1], f"{j}_izz": izz_o,
                       f"{j}_ia": link["rotor_inertia"], f"{j}_fv": link["viscous"]})
    for p in spec.parameters:
        want = sum(c * values[slot] for slot, c in expected[p.name].items())
        assert abs(p.true - want) <= 1e-10 * max(1.0, abs(want)), (p.name, p.true, want)


def test_arm3_grouping_by_pinocchio_regressor(arm3):
    """Pinocchio's regressor in DH link-frame columns: W = W_kept K with the stated groups."""
    spec, links, ref = arm3
    ps = spec.parameter_set
    ex = ("ia", "fv")
    names = slot_names(3, ex)
    K = group_matrix(ps, names)
    kept = [names.index(terms[0][1]) for terms in ps.groups]
    m = RobotModel(modelgen.derive(spec))
    worst = Worst("arm3 grouping")
    for q, qd, _, a in states(3, seed=51):
        W = dh_link_regressor(ref, links, q, qd, a, ex)
        worst("W = W_kept K", W[:, kept] @ K, W)
        worst("Y_base = W_kept", m.regressor(q, qd, qd, a), W[:, kept])
    worst.verify()


def test_arm3_perturbations_keeping_the_groups_leave_torques_unchanged(arm3):
    """Random changes of the standard link data (masses, first moments, all inertias, rotor
    inertias) projected onto the null space of the grouping map K: Pinocchio's torques of the
    changed robot equal those of arm3, and those of a generic change do not."""
    spec, links, ref = arm3
    ps = spec.parameter_set
    ex = ("ia", "fv")
    names = slot_names(3, ex)
    K = group_matrix(ps, names)
    _, _, Vt = np.linalg.svd(K)
    null = Vt[K.shape[0]:]                       # K @ null.T = 0
    assert null.shape[0] == len(names) - 14
    pi0 = np.concatenate([np.r_[link_inertia(link).toDynamicParameters(),
                                link["rotor_inertia"], link["viscous"]] for link in links])
    rng = np.random.default_rng(52)

    def build(pi):
        model = pin.Model()
        parent, placement = 0, pin.SE3.Identity()
        for i, link in enumerate(links):
            jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"q{i + 1}")
            placement = dh_placement(link)
            model.appendBodyToJoint(jid, pin.Inertia.FromDynamicParameters(pi[12 * i:12 * i + 10]),
                                    placement)
            parent = jid
        model.armature = pi[10::12].copy()
        return PinSerial(None, None, gravity=ref.model.gravity.linear, model=model,
                         fv=pi[11::12], fc=np.zeros(3))

    worst = Worst("arm3 null-space perturbations")
    generic_change = 0.0
    for trial in range(3):
        delta = null.T @ rng.normal(0, 1, null.shape[0])
        delta *= 0.3 * np.abs(pi0).max() / np.abs(delta).max()
        same = build(pi0 + delta)
        other = build(pi0 + rng.normal(0, 0.05, pi0.size) * np.abs(pi0).max())
        assert rel(K @ (pi0 + delta), K @ pi0) < 1e-12
        for q, qd, _, a in states(3, count=STATES, seed=53 + trial):
            tau = ref.tau(q, qd, a)
            worst("rnea unchanged", same.tau(q, qd, a), tau)
            generic_change = max(generic_change, rel(other.tau(q, qd, a), tau))
    worst.verify()
    assert generic_change > 1e-3


@pytest.mark.slow   # derives and compiles two robots
def test_list_mode_generated_c_matches_model(tmp_path):
    """The generated C of a list-mode spec: regressor and its offset equal the Python model."""
    import modelgen
    from pyadapt.native.bindings import load_model_lib

    text = (REPO_ROOT / "robots" / "arm3.toml").read_text()
    text = text.replace('name = "arm3"', 'name = "arm3list"').replace(
        'parameters = "base"', 'parameters = ["q3_m", "q3_mx", "q2_izz", "q1_fv"]')
    path = tmp_path / "arm3list.toml"
    path.write_text(text)
    spec = modelgen.load_spec(path)
    modelgen.build(spec, tmp_path / "gen")
    model = RobotModel(modelgen.derive(spec))
    ffi, lib = load_model_lib("arm3list", generated=tmp_path / "gen")
    ptr = lambda x: ffi.cast("double *", ffi.from_buffer(x))  # noqa: E731
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, qd, v, a = rng.normal(size=(4, 3))
        Y, t0 = np.zeros((3, 4)), np.zeros(3)
        lib.arm3list_regressor(ptr(q), ptr(qd), ptr(v), ptr(a), ptr(Y))
        lib.arm3list_regressor_offset(ptr(q), ptr(qd), ptr(v), ptr(a), ptr(t0))
        np.testing.assert_allclose(Y, model.regressor(q, qd, v, a), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(t0, model.regressor_offset(q, qd, v, a), rtol=1e-12,
                                   atol=1e-12)
        assert np.abs(t0).max() > 1e-3   # the numeric link data really is in the offset
