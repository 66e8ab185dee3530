"""Independent oracle for the serial robots arm3, ur5 and panda: the generated C kernels
(`ModelKernels`, double) against Pinocchio at seeded random states.

* ur5 and panda are loaded by Pinocchio from the same URDF files (panda's fingers locked at the
  values of the spec's `[model.lock]` with `buildReducedModel`);
* arm3 is cross-checked by building the same robot in Pinocchio from the numbers of
  robots/arm3.toml: revolute-z joints whose placements are the previous link's standard-DH
  transform Rz(theta) Tz(d) Tx(a) Rx(alpha) (built here, not taken from modelgen), link inertias
  moved from the DH link frame into the joint frame, rotor inertias as `model.armature`, and the
  viscous friction (which Pinocchio does not model) added analytically.

Checked: M, C (entrywise and Mdot = C + C^T), G, the Slotine-Li regressor, the inverse dynamics,
the forward dynamics and M^-1 of the EKF model, the EKF Jacobian (against the ABA derivatives,
-M^-1 Y and finite differences), and the base parameters (rank, torques against Pinocchio's
standard-parameter regressor, the grouping map, and the base-parameter count). Errors are
relative: max |error| / max(1, max |reference|).
"""
import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin  # the `pin` package, in the test extra
import pytest

from conftest import Worst, rel
from pyadapt.model import load_robot
from pyadapt.native.bindings import ModelKernels

ROBOTS = Path(__file__).resolve().parents[2] / "robots"
SERIAL = ["arm3", "ur5", "panda"]
TOL = 1e-9          # C against Pinocchio
FD_TOL = 1e-6       # central finite differences
STATES = 60
# base-parameter counts of the bundled URDF robots
BASE_COUNT = {"ur5": 36, "panda": 43}


class Oracle:
    """The robot's Python model, its C kernels and the Pinocchio model of the same robot."""

    def __init__(self, name):
        self.name = name
        self.m = load_robot(name)
        self.k = ModelKernels(name)
        self.n = self.m.n
        self.th = self.m.theta_true
        toml = tomllib.loads((ROBOTS / f"{name}.toml").read_text())["model"]
        self.extras = list(toml.get("extras", []))   # extra columns of the spec
        if toml["kind"] == "urdf":
            self.model = self._from_urdf(toml)
            self.fv = np.zeros(self.n)
            self.fc = np.zeros(self.n)
        else:
            self.model, self.fv, self.fc = self._from_dh(toml)
        self.data = self.model.createData()
        assert [self.model.names[i] for i in range(1, self.model.njoints)] == self.m.joints
        assert self.model.nq == self.model.nv == self.n

    @staticmethod
    def _from_urdf(toml):
        model = pin.buildModelFromUrdf(str(ROBOTS / toml["file"]))
        model.gravity = pin.Motion(np.array(toml["gravity"], float), np.zeros(3))
        lock = toml.get("lock", {})
        if lock:
            q0 = pin.neutral(model)
            ids = []
            for joint, value in lock.items():
                jid = model.getJointId(joint)
                q0[model.joints[jid].idx_q] = value
                ids.append(jid)
            model = pin.buildReducedModel(model, ids, q0)
        return model

    def _from_dh(self, toml):
        assert toml["convention"] == "dh"
        model = pin.Model()
        model.gravity = pin.Motion(np.array(toml["gravity"], float), np.zeros(3))
        parent, placement = 0, pin.SE3.Identity()
        armature, fv, fc = [], [], []
        for joint, link in zip(self.m.joints, toml["links"]):
            jid = model.addJoint(parent, pin.JointModelRZ(), placement, joint)
            post = dh_transform(link.get("a", 0.0), link.get("alpha", 0.0), link.get("d", 0.0),
                                link.get("theta", 0.0))
            ixx, iyy, izz, ixy, ixz, iyz = link["inertia"]
            Ic = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
            inertia = pin.Inertia(link["mass"], np.array(link["com"], float), Ic)
            # the link's inertia is given in DH frame i = joint frame i moved by `post`
            model.appendBodyToJoint(jid, post.act(inertia), pin.SE3.Identity())
            armature.append(link.get("rotor_inertia", 0.0))
            fv.append(link.get("viscous", 0.0))
            fc.append(link.get("coulomb", 0.0))
            parent, placement = jid, post
        model.armature = np.array(armature)
        return model, np.array(fv), np.array(fc)

    # --- Pinocchio references -------------------------------------------------------------
    def friction(self, qd):
        return self.fv * qd + self.fc * np.sign(qd)

    def M(self, q):
        M = pin.crba(self.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T      # crba fills the upper triangle only

    def C(self, q, qd):
        return pin.computeCoriolisMatrix(self.model, self.data, q, qd).copy()

    def G(self, q):
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def tau(self, q, qd, a):
        return pin.rnea(self.model, self.data, q, qd, a) + self.friction(qd)

    def qdd(self, q, qd, tau):
        return pin.aba(self.model, self.data, q, qd, tau - self.friction(qd)).copy()

    def W_std(self, q, qd, a):
        """Pinocchio's standard regressor (10 per joint, its frame convention) plus analytic
        columns for the spec's extras (rotor inertia, friction): tau = W_std @ self.pi_std()."""
        W = pin.computeJointTorqueRegressor(self.model, self.data, q, qd, a).copy()
        columns = {"rotor_inertia": a, "viscous": qd, "coulomb": np.sign(qd)}
        return np.hstack([W] + [np.diag(columns[e]) for e in self.extras])

    def pi_std(self):
        pis = [self.model.inertias[i].toDynamicParameters()
               for i in range(1, self.model.njoints)]
        values = {"rotor_inertia": np.asarray(self.model.armature), "viscous": self.fv,
                  "coulomb": self.fc}
        return np.concatenate(pis + [values[e] for e in self.extras])

    def states(self, count=STATES, seed=0):
        """Seeded random (q, qd, v, a, tau); tau = inverse dynamics at a random acceleration
        plus a random torque, so the forward dynamics stay of moderate size."""
        rng = np.random.default_rng(seed + 1000 * SERIAL.index(self.name))
        n = self.n
        for _ in range(count):
            q = rng.uniform(-np.pi, np.pi, n)
            qd, v, a = rng.normal(0, 2, n), rng.normal(0, 2, n), rng.normal(0, 5, n)
            tau = self.tau(q, qd, rng.normal(0, 3, n)) + rng.normal(0, 2, n)
            yield q, qd, v, a, tau


def dh_transform(a, alpha, d, theta):
    """Standard DH T = Rz(theta) Tz(d) Tx(a) Rx(alpha) as a Pinocchio SE3."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    Rz = np.array([[ct, -st, 0.0], [st, ct, 0.0], [0.0, 0.0, 1.0]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    T = pin.SE3(Rz, np.zeros(3)) * pin.SE3(np.eye(3), np.array([0.0, 0.0, d])) \
        * pin.SE3(np.eye(3), np.array([a, 0.0, 0.0])) * pin.SE3(Rx, np.zeros(3))
    return T


@pytest.fixture(scope="module", params=SERIAL)
def oracle(request):
    return Oracle(request.param)


# --- 1. M, C, G -------------------------------------------------------------------------------
def test_mass_coriolis_gravity_match_pinocchio(oracle):
    o, k, th = oracle, oracle.k, oracle.th
    worst = Worst()
    for q, qd, _, _, _ in o.states(seed=1):
        M = k.mass_matrix(q, th)
        C = k.coriolis_matrix(q, qd, th)
        worst("M", M, o.M(q))
        worst("M symmetric", M, M.T)
        worst("C", C, o.C(q, qd))
        worst("G", k.gravity(q, th), o.G(q))
        # Mdot along qd by central differences of the C mass matrix
        h = 1e-5 / max(1.0, np.linalg.norm(qd))
        Mdot = (k.mass_matrix(q + h * qd, th) - k.mass_matrix(q - h * qd, th)) / (2 * h)
        worst("Mdot = C + C^T", C + C.T, Mdot)
    worst.verify({"Mdot = C + C^T": FD_TOL})


# --- 2. regressor -------------------------------------------------------------------------------
def test_regressor_matches_rnea_and_slotine_li_form(oracle):
    o, k, th = oracle, oracle.k, oracle.th
    worst = Worst()
    for q, qd, v, a, _ in o.states(seed=2):
        worst("Y(q, qd, qd, a) theta", k.regressor(q, qd, qd, a) @ th, o.tau(q, qd, a))
        ref = o.M(q) @ a + o.C(q, qd) @ v + o.G(q) + o.friction(qd)
        worst("Y(q, qd, v, a) theta", k.regressor(q, qd, v, a) @ th, ref)
    worst.verify({})


# --- 3. inverse dynamics ------------------------------------------------------------------------
def test_inverse_dynamics_matches_rnea(oracle):
    o, k = oracle, oracle.k
    worst = Worst()
    for q, qd, _, a, _ in o.states(seed=3):
        worst("inverse dynamics", k.inverse_dynamics(q, qd, a), o.tau(q, qd, a))
    worst.verify({})


# --- 4. forward dynamics --------------------------------------------------------------------------
def test_forward_dynamics_and_noise_input_match_aba(oracle):
    o, k, th, n = oracle, oracle.k, oracle.th, oracle.n
    worst = Worst()
    for q, qd, _, _, tau in o.states(seed=4):
        x = np.concatenate([q, qd, th])
        f = k.ekf_f(x, tau)
        worst("f[q]", f[:n], qd)
        worst("f[qd] = aba", f[n:2 * n], o.qdd(q, qd, tau))
        worst("f[theta] = 0", f[2 * n:], np.zeros(k.p))
        Gw = k.ekf_noise_input(x)
        worst("Gw M^-1 block", Gw[n:2 * n, :n], np.linalg.inv(o.M(q)))
    worst.verify({})


# --- 5. EKF Jacobian ------------------------------------------------------------------------------
def test_ekf_jacobian_matches_aba_derivatives(oracle):
    o, k, th, n, p = oracle, oracle.k, oracle.th, oracle.n, oracle.k.p
    worst = Worst()
    for q, qd, _, _, tau in o.states(seed=5):
        x = np.concatenate([q, qd, th])
        F = k.ekf_jacobian(x, tau)
        # friction enters as a torque: aba on tau - fv qd (- fc sign qd); its qd-derivative
        # adds -M^-1 diag(fv)
        pin.computeABADerivatives(o.model, o.data, q, qd, tau - o.friction(qd))
        ddq_dq, ddq_dv = o.data.ddq_dq.copy(), o.data.ddq_dv.copy()
        Minv = np.linalg.inv(o.M(q))
        worst("d qdd / dq", F[n:2 * n, :n], ddq_dq)
        worst("d qdd / dqd", F[n:2 * n, n:2 * n], ddq_dv - Minv @ np.diag(o.fv))
        # d qdd / d theta = -M^-1 Y(q, qd, qd, qdd)
        qdd = o.qdd(q, qd, tau)
        dth = F[n:2 * n, 2 * n:]
        worst("d qdd / d theta", dth, -Minv @ k.regressor(q, qd, qd, qdd))
        # and by central differences of the C forward dynamics in theta
        fd = np.empty((n, p))
        for j in range(p):
            h = 1e-6 * max(1.0, abs(th[j]))
            e = np.zeros(2 * n + p)
            e[2 * n + j] = h
            fd[:, j] = (k.ekf_f(x + e, tau)[n:2 * n] - k.ekf_f(x - e, tau)[n:2 * n]) / (2 * h)
        worst("d qdd / d theta (FD)", dth, fd)
        # the kinematic rows: d q / dt = qd, d theta / dt = 0
        worst("F[q rows]", F[:n], np.hstack([np.zeros((n, n)), np.eye(n), np.zeros((n, p))]))
        worst("F[theta rows]", F[2 * n:], np.zeros((p, 2 * n + p)))
    worst.verify({"d qdd / d theta (FD)": FD_TOL})


# --- 6. base parameters ---------------------------------------------------------------------------
def _stacked(o, count=STATES, seed=6):
    """The C base regressor (v = qd) and Pinocchio's standard regressor at the same states."""
    Wb, Ws = [], []
    for q, qd, _, a, _ in o.states(count, seed):
        Wb.append(o.k.regressor(q, qd, qd, a))
        Ws.append(o.W_std(q, qd, a))
    return np.vstack(Wb), np.vstack(Ws)


def test_base_regressor_has_full_column_rank(oracle):
    Wb, _ = _stacked(oracle)
    p = oracle.k.p
    assert Wb.shape == (STATES * oracle.n, p)
    s = np.linalg.svd(Wb, compute_uv=False)
    ratio = s[-1] / s[0]
    rank = np.linalg.matrix_rank(Wb, tol=1e-10 * s[0])
    assert rank == p, (f"{oracle.name}: stacked base regressor rank {rank} < p = {p}; "
                       f"smallest singular value {s[-1]:.3e}, ratio to the largest {ratio:.3e}")
    assert ratio > 1e-8, f"{oracle.name}: smallest/largest singular value {ratio:.3e}"


def test_base_torques_match_pinocchio_standard_regressor(oracle):
    o = oracle
    Wb, Ws = _stacked(o)
    tau_b = Wb @ o.th
    tau_s = Ws @ o.pi_std()
    err = rel(tau_b, tau_s)
    assert err <= TOL, f"{o.name}: W_base theta_base vs W_std pi_std: {err:.2e}"


def test_grouping_map_reproduces_true_base_parameters(oracle):
    ps = oracle.m.spec.parameter_set
    assert ps.mode == "base"
    assert list(ps.names) == oracle.m.parameter_names
    true = dict(zip((s.name(ps.chain) for s in ps.slots), ps.true_slots))
    theta = np.array([sum(c * true[slot] for c, slot in terms) for terms in ps.groups])
    err = rel(theta, oracle.th)
    assert err <= TOL, f"{oracle.name}: groups @ true_slots vs theta_true: {err:.2e}"


def test_true_standard_slots_match_pinocchio_inertias(oracle):
    """The spec's standard parameters per body, moved into the joint frame, are Pinocchio's
    inertias (about the joint-frame origin) and its armature / friction."""
    o = oracle
    ps = o.m.spec.parameter_set
    true = dict(zip((s.name(ps.chain) for s in ps.slots), ps.true_slots))
    std = ("m", "mx", "my", "mz", "ixx", "ixy", "iyy", "ixz", "iyz", "izz")
    worst = Worst()
    for i, body in enumerate(ps.chain.bodies):
        pi = np.array([true[f"{body.joint}_{q}"] for q in std])
        if body.to_joint is not None:
            pi = np.array(body.to_joint) @ pi
        worst("pi", pi, o.model.inertias[i + 1].toDynamicParameters())
        extras = [true.get(f"{body.joint}_{q}", 0.0) for q in ("ia", "fv", "fc")]
        worst("extras", extras, [o.model.armature[i], o.fv[i], o.fc[i]])
    worst.verify({})


def test_base_parameter_count_matches_pinocchio_rank(oracle):
    """Independent rank determination: SVD of Pinocchio's stacked standard regressor (with
    the rotor-inertia / friction columns of arm3), zero columns dropped, columns normalised."""
    o = oracle
    _, Ws = _stacked(o, seed=7)
    norms = np.linalg.norm(Ws, axis=0)
    W = Ws[:, norms > 1e-12 * norms.max()]
    W = W / np.linalg.norm(W, axis=0)
    s = np.linalg.svd(W, compute_uv=False)
    rank = int(np.sum(s > 1e-8 * s[0]))
    gap = (f"singular values around the cut: {s[rank - 1]:.2e} (kept), "
           f"{s[rank]:.2e} (dropped)" if rank < len(s) else f"smallest {s[-1]:.2e}")
    assert rank == o.k.p == o.m.spec.parameter_set.rank["base"], (
        f"{o.name}: Pinocchio rank {rank}, p = {o.k.p}; {gap}")
    if o.name in BASE_COUNT:
        assert o.k.p == BASE_COUNT[o.name]
    if rank < len(s):
        assert s[rank] < 1e-12 * s[0] < s[rank - 1], gap   # a clear numeric gap
