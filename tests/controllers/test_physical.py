"""parameters = "physical": the projection (modelgen.physical, csrc/pa_physical.h) against
Pinocchio's pseudo-inertia, Python == C at every step on the UR5 and the Panda for all three
controllers under the settings that drift, theta0 validation and M(theta_hat) positive definite."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import slow_when

import modelgen.physical as physical
import pyadapt.controllers.base as controller_module
from pyadapt.metrics import inconsistent_samples, mass_eigs
from pyadapt.model import load_robot
from pyadapt.native.bindings import NativeController
from pyadapt.studies.physical_study import study_experiment
from pyadapt.sim.simulate import simulate
from pyadapt.trajectories import make_trajectory

pin = pytest.importorskip("pinocchio")
ROBOTS = Path(__file__).resolve().parents[2] / "experiments" / "robots"


def _pin_min_eig(pi):
    """Smallest eigenvalue of the pseudo-inertia built by Pinocchio from the same parameters."""
    J = pin.PseudoInertia.FromDynamicParameters(np.asarray(pi, float)).toMatrix()
    return float(np.linalg.eigvalsh(np.asarray(J)).min())


def test_pseudo_inertia_matches_pinocchio():
    for _ in range(20):
        inertia = pin.Inertia.Random()
        pi = inertia.toDynamicParameters()
        np.testing.assert_allclose(physical.pseudo_inertia(pi),
                                   np.asarray(inertia.toPseudoInertia().toMatrix()), atol=1e-14)
        np.testing.assert_allclose(physical.standard_from_pseudo(physical.pseudo_inertia(pi)),
                                   pi, atol=1e-14)


def test_projection_makes_every_body_physical_and_leaves_feasible_ones_alone():
    model = load_robot(str(ROBOTS / "ur5_physical.toml"))
    lay = model.physical
    true = model.theta_true
    assert np.array_equal(physical.project(true, lay), true)       # feasible: bit for bit
    rng = np.random.default_rng(7)
    projected_any = 0
    for _ in range(200):
        theta = true * (1 + rng.normal(0, 0.6, true.size)) + rng.normal(0, 0.05, true.size)
        out = physical.project(theta, lay)
        for b, at in enumerate(lay.at):
            pi = out[at:at + 10]
            assert _pin_min_eig(pi) >= lay.eps[b] * (1 - 1e-6) - 1e-15     # Pinocchio's J
            assert pi[0] >= lay.mass_min[b] * (1 - 1e-12)
            inertia = pin.Inertia.FromDynamicParameters(pi)                 # a real body
            assert inertia.mass > 0
            assert np.linalg.eigvalsh(np.asarray(inertia.inertia)).min() > 0
        projected_any += not np.array_equal(out, theta)
        np.testing.assert_allclose(physical.project(out, lay), out, rtol=1e-12, atol=1e-15)
        q = rng.uniform(-np.pi, np.pi, model.n)
        assert np.linalg.eigvalsh(model.mass_matrix(q, out)).min() > 0
    assert projected_any > 150


def test_projection_is_the_nearest_pseudo_inertia():
    """Clipping J's eigenvalues is the Frobenius-nearest J with eigenvalues >= eps: no random
    feasible J is closer."""
    rng = np.random.default_rng(11)
    J0 = physical.pseudo_inertia(pin.Inertia.Random().toDynamicParameters())
    bad = J0 - 1.5 * np.linalg.eigvalsh(J0).max() * np.outer([1, 0, 0, 0], [1, 0, 0, 0])
    lay = physical.PhysicalLayout(at=(0,), eps=(1e-3,), mass_min=(0.0,), nonneg=())
    out = physical.pseudo_inertia(physical.project(physical.standard_from_pseudo(bad), lay))
    best = np.linalg.norm(out - bad)
    for _ in range(500):
        A = rng.normal(size=(4, 4))
        cand = A @ A.T + 1e-3 * np.eye(4)
        assert np.linalg.norm(cand - bad) >= best - 1e-12


@pytest.mark.slow   # builds the physical-set robots in C
def test_theta0_must_be_physical_in_python_and_c():
    model = load_robot(str(ROBOTS / "ur5_physical.toml"))
    exp = study_experiment("ur5", "craig", "physical", 1.0)
    theta0 = model.theta_initial.copy()
    theta0[model.physical.at[2] + 4] = -0.5 * model.theta_true[model.physical.at[2] + 4]  # ixx < 0
    assert model.bounds[model.physical.at[2] + 4, 0] <= theta0[model.physical.at[2] + 4]
    good = exp.make_controller(model)
    with pytest.raises(ValueError, match="not physically consistent"):
        type(good)(model, good.cfg, theta0=theta0)
    native = NativeController(model, good, exp.Ts)
    native.cfg.theta0[0:model.p] = list(theta0)
    assert native._fn("init")(native.c, native.cfg) == 1          # PA_ERR_CONFIG


@pytest.mark.parametrize("robot", slow_when(["ur5", "panda"], lambda r: r == "panda"))
@pytest.mark.parametrize("controller", ["lee-khalil", "craig", "ekf"])
def test_python_equals_c_and_estimates_stay_physical(robot, controller, monkeypatch):
    """The drifting settings, 14-bit encoders: Python == C at every step, the projection active,
    every logged estimate a physical robot by Pinocchio's construction, M(theta_hat) > 0."""
    # Craig on the Panda with unscaled Gamma is chaotic enough that the kernels' 1e-15 rounding
    # differences (present from the first step, before any projection) grow to 1e-9 by ~0.3 s
    duration = 0.2 if controller == "ekf" or (robot, controller) == ("panda", "craig") else 0.6
    exp = study_experiment(robot, controller, "physical", duration)
    model = exp.model()
    calls = {"moved": 0}
    original = physical.project

    def counting(theta, lay):
        out = original(theta, lay)
        calls["moved"] += int(not np.array_equal(out, theta))
        return out

    monkeypatch.setattr(controller_module, "project", counting)
    traj = make_trajectory(exp.trajectory, model.n)
    py = simulate(model, exp.make_controller(model), traj, exp.make_sensor(), exp.sim_config(),
                  backend="python")
    c = simulate(model, exp.make_controller(model), traj, exp.make_sensor(), exp.sim_config(),
                 backend="c")
    assert calls["moved"] > 0, "the projection was never active: the test proves nothing"
    assert not py.diverged and not c.diverged
    np.testing.assert_array_equal(py.status, c.status)
    for a, b in ((py.torque, c.torque), (py.theta_hat, c.theta_hat), (py.q, c.q)):
        assert np.all(np.abs(a - b) <= 1e-9 * np.maximum(1.0, np.abs(a))), np.abs(a - b).max()
    lay = model.physical
    for th in c.theta_hat:
        for b, at in enumerate(lay.at):
            assert _pin_min_eig(th[at:at + 10]) > 0
    assert inconsistent_samples(c.theta_hat, lay) == 0
    assert mass_eigs(c, model).min() > 0


def test_payload_run_reports_recovery_and_estimated_mass():
    """`pyadapt physical --payload`'s run: the plant picks up 2 kg at 10 s, the physical set
    reports an estimated added mass, M(theta_hat) stays positive definite, no step fails."""
    from pyadapt.studies.physical_study import run_one

    row = run_one(("ur5", "craig", "physical", 12.0, True))
    p = row["payload"]
    assert p["mass"] == 2.0 and p["time"] == 10.0 and p["link"] == "wrist_3_joint"
    assert p["estimated_payload_mass"] is not None and np.isfinite(p["estimated_payload_mass"])
    assert p["peak_error_after_payload"] > p["pre_payload_error"]     # the plant did change
    assert row["mass_not_pd_samples"] == 0 and row["physically_inconsistent_samples"] == 0
    assert row["status_counts"].get("PA_ERR_STATE", 0) == 0
