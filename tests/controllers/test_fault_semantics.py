"""The step's fault rules (pyadapt.controllers.base, csrc/pa_step.h): Python == C at every step on
robots with friction, rotor inertia, a prismatic joint and every parameter mode, with and without
sensor faults; config and reset validation; the gates; no latching."""
from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest
from conftest import slow_when

import modelgen
from pyadapt import status as st
from pyadapt.controllers.base import Measurement, Reference
from pyadapt.controllers.craig import Craig, CraigConfig
from pyadapt.controllers.ekf import EKF, EKFConfig
from pyadapt.studies.faults import fault_arrays
from pyadapt.controllers.lee_khalil import LeeKhalil, LeeKhalilConfig
from pyadapt.sim.measurement import PositionSensor
from pyadapt.model import RobotModel, load_robot
from pyadapt.native.bindings import NativeController
from pyadapt.sim.simulate import SimConfig, simulate
from pyadapt.trajectories import make_trajectory

FIXTURES = Path(__file__).parents[1] / "fixtures"
GATE = dict(y_jump=0.5, y_stuck=0.02, reinit_after=40)


def _variant(tmp_path, name, mode):
    """The SCARA fixture with another name and parameter mode (standard, base or a list)."""
    text = (FIXTURES / "scara_rrpr.toml").read_text()
    text = text.replace('name = "scara_rrpr"', f'name = "{name}"')
    text = text.replace('parameters = "base"', f"parameters = {mode}")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return RobotModel(modelgen.derive(modelgen.load_spec(path)))


def _controller(model, kind, **extra):
    n = model.n
    M = np.diag(model.mass_matrix(np.zeros(n), model.theta_true))
    if kind == "lee-khalil":
        return LeeKhalil(model, LeeKhalilConfig(gamma=0.05, kp=list(100 * M), kv=list(20 * M),
                                                lambda0=5.0, epsilon=0.004, saturation=200.0,
                                                scale_by_initial=True, **extra))
    if kind == "craig":
        return Craig(model, CraigConfig(gamma=0.05, kp=100.0, kv=20.0, psi=5.0, K1=100.0,
                                        K2=10000.0, scale_by_initial=True, **extra))
    return EKF(model, EKFConfig(kp=100.0, kv=20.0, R=1e-6, Q1=1.0, Q2=1e-4, Ts=2e-3,
                                scale_by_initial=True, **extra))


def _pair(model, kind, duration=0.4, faults=None, bits=16, **extra):
    n = model.n
    traj = make_trajectory({"kind": "sines", "y0": [0.2, 0.5, 0.05, 0.1][:n] + [0.1] * (n - 4),
                            "amplitude": 0.1}, n)
    cfg = SimConfig(Ts=2e-3, duration=duration)
    out = []
    for backend in ("python", "c"):
        ctrl = _controller(model, kind, **extra)
        out.append(simulate(model, ctrl, traj, PositionSensor("quantize", bits=bits), cfg,
                            backend=backend, faults=faults))
    return out


def _assert_same(py, c):
    assert len(py.status) == len(c.status) > 0
    np.testing.assert_array_equal(py.status, c.status)
    for a, b in ((py.torque, c.torque), (py.q, c.q)):
        scale = np.maximum(1.0, np.abs(a))
        assert np.all(np.abs(a - b) <= 1e-9 * scale), np.abs(a - b).max()
    zp = np.concatenate([v for k, v in sorted(py.estimates.items()) if k != "P_diag"], axis=1)
    zc = np.concatenate([v for k, v in sorted(c.estimates.items())
                         if k not in ("P_diag", "z")], axis=1)
    assert np.all(np.abs(zp - zc) <= 1e-9 * np.maximum(1.0, np.abs(zp)))
    assert (py.outliers, py.recoveries) == (c.outliers, c.recoveries)


@pytest.mark.parametrize("controller", ["lee-khalil", "craig", "ekf"])
@pytest.mark.parametrize("mode", ['"base"', pytest.param('"standard"', marks=pytest.mark.slow),
                                  '["q1_m", "q2_mx", "d3_m", "q4_izz", '
                                  '"q1_fv", "d3_fc", "q2_ia"]'])
def test_python_equals_c_with_friction_rotor_and_a_prismatic_joint(tmp_path, controller, mode):
    tag = {'"base"': "b", '"standard"': "s"}.get(mode, "l")
    model = _variant(tmp_path, f"scara_{tag}", mode)
    if mode == '"standard"' and controller == "ekf":
        pytest.skip("52 parameters: the Python EKF reference is too slow for the default suite")
    py, c = _pair(model, controller)
    assert not py.diverged and np.all(py.status == st.PA_OK)
    _assert_same(py, c)


@pytest.mark.parametrize("fixture", ["lift1", "pend1"])
@pytest.mark.parametrize("controller", ["lee-khalil", "craig", "ekf"])
def test_python_equals_c_on_one_joint_robots(fixture, controller):
    """n = 1: a vertical prismatic joint (rotor inertia, viscous and smooth Coulomb friction,
    base parameters) and a revolute joint on a tilted axis (standard parameters)."""
    model = RobotModel(modelgen.derive(modelgen.load_spec(FIXTURES / f"{fixture}.toml")))
    traj = make_trajectory({"kind": "sines", "y0": [0.1], "amplitude": 0.1}, 1)
    out = [simulate(model, _controller(model, controller), traj,
                    PositionSensor("quantize", bits=16), SimConfig(Ts=2e-3, duration=1.0),
                    backend=backend) for backend in ("python", "c")]
    assert not out[0].diverged and np.all(out[0].status == st.PA_OK)
    _assert_same(*out)


@pytest.mark.parametrize("robot", ["arm3", "carleton"])
@pytest.mark.parametrize("controller", ["lee-khalil", "craig", "ekf"])
def test_python_equals_c_on_bundled_robots_with_friction_and_gravity(robot, controller):
    model = load_robot(robot)
    py, c = _pair_paper(model, controller) if robot == "carleton" else _pair(model, controller)
    _assert_same(py, c)


def _pair_paper(model, controller):
    from pyadapt.studies.experiment import load_experiment
    exp = load_experiment(Path(__file__).parents[2] / "experiments"
                          / f"carleton_{controller.replace('-', '_')}.toml")
    exp = dataclasses.replace(exp, duration=0.4)
    out = []
    for backend in ("python", "c"):
        out.append(simulate(model, exp.make_controller(model),
                            make_trajectory(exp.trajectory, model.n), exp.make_sensor(),
                            exp.sim_config(), backend=backend))
    return out


FAULTS = [("nan", 30, "all"), ("+1e300", 5, "0"), ("jump+1", 30, "0"), ("jump+1", 60, "0"),
          ("stuck", 100, "all"), ("-inf", 1, "all")]
# by default one dropout, one jump and one stuck sensor; the others in the slow run
FAULTS_PARAMS = slow_when(FAULTS, lambda f: f not in FAULTS[::2])


@pytest.mark.parametrize("controller", ["lee-khalil", "craig", "ekf"])
@pytest.mark.parametrize("fault,samples,joints", FAULTS_PARAMS)
def test_python_equals_c_under_sensor_faults(tmp_path, controller, fault, samples, joints):
    """Same statuses, torques and states in both backends through the gate, the rejection runs
    and the re-initialisation (reinit_after = 40 samples: the 60-sample jump is taken for a move
    and re-initialised twice, on and off; the arm then has a 1 rad error to work off, which
    this short run does not check)."""
    model = _variant(tmp_path, "scara_f", '"base"')
    steps = 250
    faults = fault_arrays(fault, 50, samples, steps, model.n, joints)
    extra = dict(GATE, **({"gate_chi2": 100.0} if controller == "ekf" else {}))
    py, c = _pair(model, controller, duration=steps * 2e-3, faults=faults, **extra)
    _assert_same(py, c)
    assert np.all(np.isfinite(py.torque))
    assert py.outliers >= (0 if fault == "stuck" else 1)
    if samples > GATE["reinit_after"] and fault == "jump+1":
        assert py.recoveries >= 2                         # on, then off again
    else:
        assert py.status[-1] == st.PA_OK                  # back after the fault
        assert py.recoveries <= 1                         # the EKF's restart after a dropout


@pytest.mark.parametrize("controller", ["lee-khalil", "craig", "ekf"])
def test_a_failed_stage_never_latches(controller):
    """An estimate that makes M(theta_hat) indefinite: the step reports PA_ERR_STATE, returns a
    finite torque, re-initialises and is back to PA_OK (the old core froze the state for good)."""
    model = load_robot("planar2")
    ctrl = _controller(model, controller, reinit_after=3)
    native = NativeController(model, ctrl, 2e-3)
    for c in (ctrl, native):
        c.reset(np.zeros(2), Reference(np.zeros(2), np.zeros(2), np.zeros(2)))
    ref = Reference(np.array([0.1, 0.2]), np.zeros(2), np.zeros(2))
    ctrl.z[4:6] = -50.0            # M = [[t1 + 2 t2 (1 + cos q2), .], .] is then indefinite
    native.c.z[4] = native.c.z[5] = -50.0
    statuses = {"py": [], "c": []}
    for _ in range(8):
        for key, c in (("py", ctrl), ("c", native)):
            tau = c.step(Measurement(np.array([0.1, 0.2])), ref, 2e-3)
            assert np.all(np.isfinite(tau))
            statuses[key].append(c.last_status)
    assert statuses["py"] == statuses["c"]
    assert statuses["py"][0] == st.PA_ERR_STATE and statuses["py"][1:] == [st.PA_OK] * 7
    np.testing.assert_allclose(native.z, ctrl.z, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("controller", ["lee-khalil", "craig", "ekf"])
def test_a_restart_puts_a_blind_joint_at_its_prediction(controller):
    """Joint 1 has been blind for 40 samples while its reference moved 0.08 rad when a stage
    fails and the state is re-initialised: the seen joint restarts from its measurement, the
    blind one from its prediction (its last accepted measurement is as old as the blind
    run). Python and C alike."""
    model = load_robot("planar2")
    ctrl = _controller(model, controller, reinit_after=1000)
    native = NativeController(model, ctrl, 2e-3)
    for c in (ctrl, native):
        c.reset(np.zeros(2), Reference(np.zeros(2), np.zeros(2), np.zeros(2)))
    Ts, v = 2e-3, 1.0

    def ref(k):
        return Reference(np.array([0.0, v * k * Ts]), np.array([0.0, v]), np.zeros(2))

    for k in range(60):                       # joint 1 seen for 20 samples, then blind
        y = ref(k).q.copy()
        if k >= 20:
            y[1] = np.nan
        for c in (ctrl, native):
            c.step(Measurement(y), ref(k), Ts)
    yhat = ctrl.predict(ctrl.z.copy(), ref(60))
    assert abs(yhat[1] - ctrl.y_last[1]) > 0.03
    ctrl.z[4:6] = -50.0                       # M(theta_hat) indefinite: the step fails
    native.c.z[4] = native.c.z[5] = -50.0
    y = np.array([0.01, np.nan])
    for c in (ctrl, native):
        c.step(Measurement(y), ref(60), Ts)
        assert c.last_status == st.PA_ERR_STATE
    np.testing.assert_allclose(native.z, ctrl.z, rtol=1e-9, atol=1e-12)
    after = ctrl.predict(ctrl.z.copy(), ref(60))
    assert after[0] == pytest.approx(0.01, abs=1e-12)
    assert after[1] == pytest.approx(yhat[1], abs=1e-12)


def test_outliers_never_move_the_estimates_out_of_bounds():
    """+1000 rad and +1 rad samples: rejected (PA_WARN_OUTLIER), theta_hat unchanged by them and
    inside its bounds; the EKF's estimate no longer explodes."""
    model = load_robot("planar2")
    for kind in ("lee-khalil", "craig", "ekf"):
        ctrl = _controller(model, kind, y_jump=0.5, reinit_after=100)
        ctrl.reset(np.zeros(2), Reference(np.zeros(2), np.zeros(2), np.zeros(2)))
        ref = Reference(np.zeros(2), np.zeros(2), np.zeros(2))
        theta = ctrl.z[4:6].copy()
        for y in ([1000.0, 0.0], [0.0, 1.0], [np.nan, np.inf]):
            ctrl.step(Measurement(np.array(y)), ref, 2e-3)
            assert ctrl.last_status == st.PA_WARN_OUTLIER
            np.testing.assert_array_equal(ctrl.z[4:6], theta)
        assert ctrl.outliers == 3


def _c_init(model, controller, **fields):
    ctrl = _controller(model, controller)
    native = NativeController(model, ctrl, 2e-3)
    for key, value in fields.items():
        target = getattr(native.cfg, key)
        if isinstance(value, list):
            target[0:len(value)] = value
        else:
            setattr(native.cfg, key, value)
    return native._fn("init")(native.c, native.cfg)


INF = float("inf")
BAD_CONFIG = {
    "lee-khalil": [("Ts", INF), ("gamma", [INF]), ("L1", [INF]), ("L2", [INF]),
                   ("lambda0", INF), ("epsilon", INF), ("kp", [float("nan")]), ("delta", 0.0),
                   ("theta0", [100.0]), ("y_jump", [INF]), ("reinit_after", 0),
                   ("y_min", [1.0]), ("saturation", [INF]), ("integrator", 2),
                   ("saturation_hold", -1)],
    "craig": [("Ts", INF), ("gamma", [INF]), ("K1", [INF]), ("psi", [-1.0]),
              ("theta0", [-100.0]), ("y_stuck", [float("nan")]), ("position_measured", 2),
              ("integrator", -1), ("saturation_hold", -1)],
    "ekf": [("Ts", INF), ("Q1", [INF]), ("Q2", [INF]), ("P0", [INF]), ("R", [0.0]),
            ("theta0", [100.0]), ("gate_chi2", INF), ("lower", [5.0]), ("integrator", 7)],
}


@pytest.mark.parametrize("controller", ["lee-khalil", "craig", "ekf"])
def test_every_bad_config_field_is_rejected(controller):
    model = load_robot("planar2")
    assert _c_init(model, controller) == st.PA_OK
    for key, value in BAD_CONFIG[controller]:
        assert _c_init(model, controller, **{key: value}) == st.PA_ERR_CONFIG, key


@pytest.mark.parametrize("controller", ["lee-khalil", "craig", "ekf"])
def test_reset_with_non_finite_input_keeps_the_state(controller):
    model = load_robot("planar2")
    ctrl = _controller(model, controller)
    native = NativeController(model, ctrl, 2e-3)
    ref0 = Reference(np.zeros(2), np.zeros(2), np.zeros(2))
    for c in (ctrl, native):
        assert c.reset(np.array([0.1, 0.2]), ref0) == st.PA_OK
        z = c.z.copy()
        assert c.reset(np.array([np.nan, 0.0]), ref0) == st.PA_ERR_INPUT
        np.testing.assert_array_equal(c.z, z)
        c.step(Measurement(np.array([0.1, 0.2])), ref0, 2e-3)
        assert c.last_status == st.PA_OK


def test_python_config_checks_match_the_c_init():
    model = load_robot("planar2")
    with pytest.raises(ValueError, match="theta0"):
        LeeKhalil(model, LeeKhalilConfig(), theta0=[100.0, 1.0])
    with pytest.raises(ValueError, match="reinit_after"):
        Craig(model, CraigConfig(reinit_after=0))
    with pytest.raises(ValueError, match="saturation_hold"):
        LeeKhalil(model, LeeKhalilConfig(saturation_hold=-1))
    with pytest.raises(ValueError, match="saturation_hold"):
        Craig(model, CraigConfig(saturation_hold=2.5))
    with pytest.raises(ValueError, match="y_min"):
        EKF(model, EKFConfig(y_min=1.0, y_max=0.0))


def test_metrics_report_mass_eigenvalue_statuses_outliers_and_recoveries(tmp_path):
    from pyadapt.metrics import run_metrics
    model = _variant(tmp_path, "scara_m", '"base"')
    steps = 200
    faults = fault_arrays("nan", 50, 20, steps, model.n, "0")
    _, c = _pair(model, "craig", duration=steps * 2e-3, faults=faults, **GATE)
    m = run_metrics(c, model)
    assert m["status_counts"]["PA_WARN_OUTLIER"] == 20 == m["outliers"]
    assert sum(m["status_counts"].values()) == steps
    M = [model.mass_matrix(q, t) for q, t in zip(c.estimates["q_hat"], c.theta_hat)]
    assert m["min_mass_eig"] == pytest.approx(min(np.linalg.eigvalsh(x).min() for x in M))
    assert m["min_mass_eig"] > 0 and m["recoveries"] == 0


@pytest.mark.parametrize("controller", ["lee-khalil", "craig"])
def test_first_sample_after_a_dropout_resyncs_the_joint(controller):
    """Lee-Khalil and Craig set a joint's position estimate to the first accepted sample after a
    run of rejections (the blind extrapolation is discarded); Python and C alike."""
    model = load_robot("planar2")
    ctrl = _controller(model, controller, y_jump=0.5, reinit_after=1000)
    native = NativeController(model, ctrl, 2e-3)
    zero = Reference(np.zeros(2), np.zeros(2), np.zeros(2))
    for c in (ctrl, native):
        c.reset(np.zeros(2), zero)
    ref = Reference(np.array([0.0, 0.0]), np.zeros(2), np.zeros(2))
    for c in (ctrl, native):
        for _ in range(30):                        # joint 1 blind for 30 samples
            c.step(Measurement(np.array([0.0, np.nan])), ref, 2e-3)
            assert c.last_status == st.PA_WARN_OUTLIER
    y = np.array([0.0, 0.3])                       # back, 0.3 rad from the blind estimate
    before = ctrl.predict(ctrl.z.copy(), ref)[1]
    assert abs(before - 0.3) > 0.2
    for c in (ctrl, native):
        c.step(Measurement(y), ref, 2e-3)
        assert c.last_status == st.PA_OK
    np.testing.assert_allclose(native.z, ctrl.z, rtol=1e-9, atol=1e-12)
    # one RK4 step from the re-synced estimate: within a velocity * Ts of the measurement
    after = ctrl.predict(ctrl.z.copy(), ref)[1]
    assert abs(after - 0.3) < 0.01


@pytest.mark.parametrize("kind", ["lee-khalil", "craig", "ekf"])
def test_a_stuck_reading_re_anchors_the_joint_where_the_reference_took_it(kind):
    """Until the reference has moved y_stuck the frozen reading is accepted; at the sample it
    is found stuck the joint's position estimate becomes the frozen value plus the reference's
    motion since the reading last changed, its velocity the reference's -- once per stuck run
    (Python here; C == Python under stuck faults is checked above)."""
    model = load_robot("planar2")
    ctrl = _controller(model, kind, **GATE)
    calls = []
    original = ctrl.follow_reference

    def spy(z, i, pos, ref):
        calls.append((i, pos, ref.q[i], ref.qd[i]))
        original(z, i, pos, ref)
        assert ctrl.predict(z, ref)[i] == pytest.approx(pos, abs=1e-12)

    ctrl.follow_reference = spy
    Ts, w = 2e-3, 2.0
    frozen = None
    for k in range(140):                   # found stuck near sample 100; reinit_after is 40
        t = k * Ts
        ref = Reference(np.array([0.1 * np.sin(w * t), 0.0]),
                        np.array([0.1 * w * np.cos(w * t), 0.0]),
                        np.array([-0.1 * w * w * np.sin(w * t), 0.0]))
        y = ref.q.copy()
        if k >= 50:                        # joint 0's sensor freezes at sample 50
            frozen = y[0] if frozen is None else frozen
            y[0] = frozen
        ctrl.step(Measurement(y), ref, Ts)
    assert len(calls) == 1                 # once, not at every stuck sample
    q_change = 0.1 * np.sin(w * 50 * Ts)   # q_d at the last sample whose reading changed
    i, pos, q_now, qd_now = calls[0]
    assert i == 0 and pos == pytest.approx(frozen + q_now - q_change, abs=1e-12)
    # found once the reference had moved y_stuck since the freeze, not later
    assert GATE["y_stuck"] < abs(q_now - q_change) < GATE["y_stuck"] + 0.1 * w * Ts


def _sine_ref(k, Ts=2e-3, w=2.0):
    t = k * Ts
    return Reference(np.array([0.1 * np.sin(w * t), 0.0]), np.array([0.1 * w * np.cos(w * t), 0.0]),
                     np.array([-0.1 * w * w * np.sin(w * t), 0.0]))


def _both(model, kind, **extra):
    """A Python controller and its C twin, reset at rest on the reference's start."""
    ctrl = _controller(model, kind, **extra)
    native = NativeController(model, ctrl, 2e-3)
    for c in (ctrl, native):
        c.reset(np.zeros(2), _sine_ref(0))
    return ctrl, native


def _counters(c):
    return c.counters if isinstance(c, NativeController) else {"recoveries": c.recoveries}


def _freeze_joint0(ctrl, native, samples=150):
    """Joint 0's reading frozen from sample 50 on (found stuck near sample 100)."""
    frozen = None
    for k in range(samples):
        ref = _sine_ref(k)
        y = ref.q.copy()
        if k >= 50:
            frozen = y[0] if frozen is None else frozen
            y[0] = frozen
        for c in (ctrl, native):
            c.step(Measurement(y), ref, 2e-3)
    return frozen


@pytest.mark.parametrize("kind", ["lee-khalil", "craig", "ekf"])
def test_a_joint_back_from_a_dropout_beyond_the_jump_gate_restarts_from_its_reading(kind):
    """Joint 0's sensor drops out (NaN) and comes back 0.8 rad from the blind estimate (beyond
    the 0.5 rad jump gate: the arm drifted while it was blind). The first live sample is an
    outlier; the second, within y_jump of the first, restarts the joint from it (one recovery)
    and the step is PA_OK. After a jump (a finite offset, never a dropout) the same readings
    stay outliers. Python and C alike."""
    model = load_robot("planar2")
    extra = dict(GATE, **({"gate_chi2": 100.0} if kind == "ekf" else {}))
    for dropout in (True, False):
        ctrl, native = _both(model, kind, **extra)
        for k in range(150):
            ref = _sine_ref(k)
            y = ref.q.copy()
            if k >= 120:                       # 30 samples: fewer than reinit_after
                y[0] = np.nan if dropout else y[0] + 3.0
            for c in (ctrl, native):
                c.step(Measurement(y), ref, 2e-3)
                assert k < 120 or c.last_status == st.PA_WARN_OUTLIER
        assert ctrl.lost[0] == dropout and native.c.guard.lost[0] == int(dropout)
        before = [_counters(c)["recoveries"] for c in (ctrl, native)]
        offset = ctrl.predict(ctrl.z.copy(), _sine_ref(150))[0] + 0.8 - _sine_ref(150).q[0]
        for k, status in ((150, st.PA_WARN_OUTLIER), (151, st.PA_OK if dropout else
                                                      st.PA_WARN_OUTLIER)):
            ref = _sine_ref(k)
            y = np.array([ref.q[0] + offset, ref.q[1]])
            for c in (ctrl, native):
                c.step(Measurement(y), ref, 2e-3)
                assert c.last_status == status
        after = [_counters(c)["recoveries"] for c in (ctrl, native)]
        assert after == [b + int(dropout) for b in before]
        np.testing.assert_allclose(native.z, ctrl.z, rtol=1e-9, atol=1e-12)
        if dropout:
            assert not ctrl.lost[0] and native.c.guard.lost[0] == 0
            assert abs(ctrl.predict(ctrl.z.copy(), _sine_ref(152))[0] - y[0]) < 0.02


@pytest.mark.parametrize("kind", ["lee-khalil", "craig", "ekf"])
def test_a_stuck_reading_that_moves_again_restarts_the_joint_from_it(kind):
    """Joint 0's sensor freezes, is found stuck, and comes back 0.8 rad from the blind estimate
    (beyond the 0.5 rad jump gate: the arm drifted while it was blind). The first live sample
    is still an outlier (it jumped from the frozen value); the second, consistent with the first,
    restarts the joint from it (one recovery) and the step is PA_OK. A single garbage word after
    the freeze restarts nothing, and the same 0.8 rad jump from a sensor that was never stuck is
    an outlier. Python and C alike."""
    model = load_robot("planar2")
    extra = dict(GATE, **({"gate_chi2": 100.0} if kind == "ekf" else {}))
    ctrl, native = _both(model, kind, **extra)
    _freeze_joint0(ctrl, native)
    assert ctrl.last_status == native.last_status == st.PA_WARN_OUTLIER
    assert ctrl.stuck[0] and native.c.guard.stuck[0] == 1
    before = [_counters(c)["recoveries"] for c in (ctrl, native)]
    offset = ctrl.predict(ctrl.z.copy(), _sine_ref(150))[0] + 0.8 - _sine_ref(150).q[0]
    for k, status in ((150, st.PA_WARN_OUTLIER), (151, st.PA_OK)):
        ref = _sine_ref(k)
        y = np.array([ref.q[0] + offset, ref.q[1]])
        for c in (ctrl, native):
            c.step(Measurement(y), ref, 2e-3)
            assert c.last_status == status
    assert [_counters(c)["recoveries"] for c in (ctrl, native)] == [b + 1 for b in before]
    assert not ctrl.stuck[0] and native.c.guard.stuck[0] == 0
    np.testing.assert_allclose(native.z, ctrl.z, rtol=1e-9, atol=1e-12)
    assert abs(ctrl.predict(ctrl.z.copy(), _sine_ref(152))[0] - y[0]) < 0.02
    # one garbage word after the freeze, then the frozen value again: no restart
    ctrl, native = _both(model, kind, **extra)
    frozen = _freeze_joint0(ctrl, native)
    before = [_counters(c)["recoveries"] for c in (ctrl, native)]
    for k, y0 in ((150, 3.0), (151, frozen), (152, frozen)):
        for c in (ctrl, native):
            c.step(Measurement(np.array([y0, _sine_ref(k).q[1]])), _sine_ref(k), 2e-3)
            assert k > 150 or c.last_status == st.PA_WARN_OUTLIER
        assert abs(ctrl.predict(ctrl.z.copy(), _sine_ref(k))[0] - frozen) < 0.2
    assert [_counters(c)["recoveries"] for c in (ctrl, native)] == before
    np.testing.assert_allclose(native.z, ctrl.z, rtol=1e-9, atol=1e-12)
    # the same jump from a live sensor is an outlier
    ctrl, native = _both(model, kind, **extra)
    for k in range(150):
        for c in (ctrl, native):
            c.step(Measurement(_sine_ref(k).q), _sine_ref(k), 2e-3)
    ref = _sine_ref(150)
    for c in (ctrl, native):
        c.step(Measurement(ref.q + np.array([0.8, 0.0])), ref, 2e-3)
        assert c.last_status == st.PA_WARN_OUTLIER


@pytest.mark.parametrize("kind", ["lee-khalil", "craig", "ekf"])
def test_a_joint_waiting_for_an_approaching_reference_is_not_stuck(kind):
    """An arm at rest 0.1 rad from the reference, which comes towards it: the unchanged
    reading is explained while the reference is still further than y_stuck away, so nothing
    is rejected. From there the reference moves on y_stuck (to the reading) with the reading
    unchanged: then it is stuck. Python and C alike."""
    model = load_robot("planar2")
    ctrl, native = _both(model, kind, **dict(GATE, reinit_after=1000))   # no bound here
    y = np.array([0.1, 0.0])
    for c in (ctrl, native):
        c.reset(y, Reference(np.zeros(2), np.zeros(2), np.zeros(2)))
    v, Ts = 0.2, 2e-3                      # the reference ramps from 0 towards 0.1 rad
    statuses = {"py": [], "c": []}
    for k in range(1, 700):
        ref = Reference(np.array([v * k * Ts, 0.0]), np.array([v, 0.0]), np.zeros(2))
        for key, c in (("py", ctrl), ("c", native)):
            c.step(Measurement(y), ref, Ts)
            statuses[key].append(c.last_status)
    assert statuses["py"] == statuses["c"]
    at = int(round(0.1 / (v * Ts)))         # the sample the reference reaches the reading
    assert set(statuses["py"][:at - 3]) == {st.PA_OK}
    assert st.PA_WARN_OUTLIER in statuses["py"][at - 3:at + 2]


@pytest.mark.parametrize("kind", ["lee-khalil", "craig", "ekf"])
def test_waiting_explains_a_frozen_reading_for_at_most_reinit_after_samples(kind):
    """The reference creeps towards a reading that never changes and never arrives: after
    reinit_after samples of waiting the reading is found stuck all the same (a frozen sensor is
    not hidden for good by a slow reference). Python and C alike."""
    model = load_robot("planar2")
    ctrl, native = _both(model, kind, **GATE)
    y = np.array([0.3, 0.0])
    for c in (ctrl, native):
        c.reset(y, Reference(np.zeros(2), np.zeros(2), np.zeros(2)))
    statuses = {"py": [], "c": []}
    for k in range(1, 200):                # 1e-3 rad per sample, from 0 towards 0.3 rad
        ref = Reference(np.array([1e-3 * k, 0.0]), np.array([0.5, 0.0]), np.zeros(2))
        for key, c in (("py", ctrl), ("c", native)):
            c.step(Measurement(y), ref, 2e-3)
            statuses[key].append(c.last_status)
    assert statuses["py"] == statuses["c"]
    first = statuses["py"].index(st.PA_WARN_OUTLIER)     # sample first + 1
    # waiting ends after reinit_after unchanged samples; then the reference moves y_stuck
    assert GATE["reinit_after"] <= first <= GATE["reinit_after"] + GATE["y_stuck"] / 1e-3 + 1


@pytest.mark.parametrize("kind", ["lee-khalil", "craig"])
def test_a_saturated_torque_freezes_the_adaptation(kind):
    """Lee-Khalil's and Craig's adaptation laws assume that the law's torque is applied: on a
    sample whose torque is clipped at the actuator limit theta_hat does not move, and it does
    with the limit lifted. The EKF, whose model takes the applied torque, keeps estimating.
    Python and C alike."""
    model = load_robot("planar2")
    moved = {}
    for limit in (1e-3, None):
        m = copy.copy(model)
        m.torque_limit = None if limit is None else np.full(2, limit)
        ctrl = _controller(m, kind)
        native = NativeController(m, ctrl, 2e-3)
        ref0 = Reference(np.zeros(2), np.zeros(2), np.zeros(2))
        for c in (ctrl, native):
            c.reset(np.zeros(2), ref0)
        theta0 = ctrl.z[ctrl.theta_at:].copy()
        ref = Reference(np.array([0.3, -0.2]), np.array([0.5, 0.5]), np.array([1.0, 1.0]))
        for _ in range(5):
            for c in (ctrl, native):
                c.step(Measurement(np.array([0.01, -0.01])), ref, 2e-3)
        np.testing.assert_allclose(native.z, ctrl.z, rtol=1e-9, atol=1e-12)
        moved[limit] = np.abs(ctrl.z[ctrl.theta_at:] - theta0).max()
    assert moved[1e-3] == 0.0 and moved[None] > 1e-9


@pytest.mark.parametrize("kind", ["lee-khalil", "craig"])
@pytest.mark.parametrize("hold", [0, 6])
def test_saturation_hold_keeps_the_adaptation_frozen_after_a_clip(kind, hold):
    """saturation_hold = h: the adaptation stays frozen on a clipped sample and the h samples
    after it (Lee-Khalil: its T^s saturation counts as clipped when h > 0; with h = 0 it adapts
    through T^s, the paper's law). A large error clips the first samples; theta_hat is then
    constant exactly where the rule says, and moves elsewhere. Python and C alike."""
    model = copy.copy(load_robot("planar2"))
    if kind == "lee-khalil":               # the law's own saturation T^s clips, not the limit
        model.torque_limit = None
        ctrl = LeeKhalil(model, LeeKhalilConfig(gamma=0.05, kp=100.0, kv=20.0, lambda0=5.0,
                                                epsilon=0.004, saturation=20.0,
                                                scale_by_initial=True, saturation_hold=hold))
    else:
        model.torque_limit = np.full(2, 20.0)
        ctrl = _controller(model, kind, saturation_hold=hold)
    native = NativeController(model, ctrl, 2e-3)
    for c in (ctrl, native):
        c.reset(np.zeros(2), _sine_ref(0))
    clipped, moved, steps = [], [], 100
    for k in range(steps):
        ref = _sine_ref(k)
        y = ref.q + (0.03 if k < 3 else 1e-3)      # a large error for 3 samples, then small
        before = ctrl.z[ctrl.theta_at:].copy()
        tau = ctrl.step(Measurement(y), ref, 2e-3)
        tau_c = native.step(Measurement(y), ref, 2e-3)
        np.testing.assert_allclose(tau_c, tau, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(native.z, ctrl.z, rtol=1e-9, atol=1e-12)
        clipped.append(bool(np.any(np.abs(tau) >= 20.0)))
        moved.append(bool(np.any(ctrl.z[ctrl.theta_at:] != before)))
    last = max(k for k in range(steps) if clipped[k])
    assert last + hold + 10 < steps                # the clipping ends within the run
    for k in range(steps):
        counts = clipped[k] and (kind == "craig" or hold > 0)
        held = hold > 0 and any(clipped[j] for j in range(max(0, k - hold), k))
        assert moved[k] == (not (counts or held)), (k, clipped[:k + 1], moved[:k + 1])
    if kind == "craig" or hold > 0:
        assert not any(moved[last:last + hold + 1]) and all(moved[last + hold + 1:])
    else:
        assert all(moved)                          # the paper's Lee-Khalil adapts through T^s


def test_the_ekf_keeps_estimating_under_a_clipped_torque():
    """The EKF's model takes the applied torque, so clipping does not freeze it: theta_hat
    moves over samples whose torque is clipped, the same in Python and C."""
    model = copy.copy(load_robot("planar2"))
    model.torque_limit = np.full(2, 1e-3)
    ctrl = _controller(model, "ekf")
    native = NativeController(model, ctrl, 2e-3)
    for c in (ctrl, native):
        c.reset(np.zeros(2), Reference(np.zeros(2), np.zeros(2), np.zeros(2)))
    theta0 = ctrl.z[4:6].copy()
    ref = Reference(np.array([0.3, -0.2]), np.array([0.5, 0.5]), np.array([1.0, 1.0]))
    for k in range(5):
        for c in (ctrl, native):
            tau = c.step(Measurement(np.array([0.01, -0.01]) * (k + 1)), ref, 2e-3)
            assert np.all(np.abs(tau) == 1e-3)             # clipped at every sample
    np.testing.assert_allclose(native.z, ctrl.z, rtol=1e-9, atol=1e-12)
    assert np.abs(ctrl.z[4:6] - theta0).max() > 1e-9


@pytest.mark.parametrize("controller", ["lee-khalil", "craig", "ekf"])
@pytest.mark.parametrize("fault", slow_when([None, ("nan", 30, "all"), ("jump+1", 30, "0"),
                                             ("stuck", 100, "all")],
                                            lambda f: f not in (None, ("nan", 30, "all")),
                                            unpack=False))
def test_discrete_integrator_python_equals_c(tmp_path, controller, fault):
    """integrator = "discrete" (one model evaluation per sample) is the same in both backends
    on the SCARA with friction, rotor inertia and a prismatic joint, nominal and under faults."""
    model = _variant(tmp_path, "scara_d", '"base"')
    steps = 250
    faults = None if fault is None else fault_arrays(fault[0], 50, fault[1], steps, model.n,
                                                     fault[2])
    extra = dict(GATE, integrator="discrete",
                 **({"gate_chi2": 100.0} if controller == "ekf" else {}))
    py, c = _pair(model, controller, duration=steps * 2e-3, faults=faults, **extra)
    _assert_same(py, c)
    assert not py.diverged and np.all(np.isfinite(py.torque))
    assert py.status[-1] == st.PA_OK
    # it is the discrete form: not the RK4 run's numbers
    rk4, _ = _pair(model, controller, duration=steps * 2e-3, faults=faults, **dict(extra,
                                                                                 integrator="rk4"))
    assert np.abs(rk4.torque - py.torque).max() > 1e-6


@pytest.mark.parametrize("integrator", ["rk4", "discrete"])
def test_pd_check_every_k_samples_is_the_same_in_python_and_c(tmp_path, integrator):
    """pd_check_every = 7 on the SCARA under a dropout: the same statuses, torques and states in
    both backends (the full check runs on the same samples)."""
    model = _variant(tmp_path, "scara_pd", '"base"')
    steps = 250
    faults = fault_arrays("nan", 50, 30, steps, model.n, "all")
    py, c = _pair(model, "ekf", duration=steps * 2e-3, faults=faults,
                  **dict(GATE, gate_chi2=100.0, integrator=integrator, pd_check_every=7))
    _assert_same(py, c)
    assert not py.diverged and py.status[-1] == st.PA_OK


@pytest.mark.parametrize("every,first", [(0, 1), (1, 1), (5, 5)])
def test_an_indefinite_covariance_is_caught_at_the_next_full_check(every, first):
    """P indefinite with a positive diagonal passes the cheap check between full checks and is
    reported (PA_WARN_COVARIANCE) at the next sample that is a multiple of pd_check_every, in
    Python and in C; a negative variance is caught at once by the cheap check."""
    model = load_robot("planar2")
    ctrl = _controller(model, "ekf", pd_check_every=every)
    native = NativeController(model, ctrl, 2e-3)
    ref = Reference(np.zeros(2), np.zeros(2), np.zeros(2))
    nx = ctrl.nx
    bad = ctrl.P0.copy()                          # theta block indefinite, diagonal as P0
    bad[4, 5] = bad[5, 4] = 2.0 * np.sqrt(bad[4, 4] * bad[5, 5])
    statuses = {}

    def set_covariance(c, P):
        z = c.z if c is ctrl else native.c.z        # the reference's array, the C struct's
        for i, v in enumerate(np.ravel(P)):
            z[nx + i] = v

    for key, c in (("py", ctrl), ("c", native)):
        c.reset(np.zeros(2), ref)
        set_covariance(c, bad)
        statuses[key] = []
        for _ in range(first):
            c.step(Measurement(np.zeros(2)), ref, 2e-3)
            statuses[key].append(c.last_status)
    assert statuses["py"] == statuses["c"]
    assert statuses["py"] == [st.PA_OK] * (first - 1) + [st.PA_WARN_COVARIANCE], statuses
    for key, c in (("py", ctrl), ("c", native)):   # a negative variance: caught at once
        c.reset(np.zeros(2), ref)
        P = ctrl.P0.copy()
        P[5, 5] = -P[5, 5]
        set_covariance(c, P)
        c.step(Measurement(np.zeros(2)), ref, 2e-3)
        assert c.last_status == st.PA_WARN_COVARIANCE, key
