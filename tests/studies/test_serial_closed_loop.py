"""UR5 and Panda (base parameters) in closed loop with all three controllers: the C core equals
the Python reference step by step, and the experiment files run without divergence with the
adaptation doing its job (experiments/{ur5,panda}_{lee_khalil,craig,ekf}.toml)."""
import numpy as np
import pytest

from pyadapt.studies.experiment import load_experiment, run_experiment
from pyadapt.paths import REPO_ROOT

EXPERIMENTS = REPO_ROOT / "experiments"
CASES = [(r, c) for r in ("ur5", "panda") for c in ("lee_khalil", "craig", "ekf")]


def _experiment(robot, controller, duration=None, **params):
    exp = load_experiment(EXPERIMENTS / f"{robot}_{controller}.toml")
    if duration is not None:
        exp.duration = duration
    exp.params.update(params)
    return exp


@pytest.mark.parametrize("robot,controller", CASES)
def test_c_matches_python_reference_every_step(robot, controller):
    exp = _experiment(robot, controller, duration=0.3)
    py, _ = run_experiment(exp, backend="python")
    c, _ = run_experiment(exp, backend="c")
    assert not py.diverged and not c.diverged
    assert len(py.t) == len(c.t) == 150
    tol = lambda ref: 1e-9 * np.maximum(1.0, np.abs(ref))  # noqa: E731
    for key in ("torque", "q", "qd", "theta_hat"):
        ref, out = getattr(py, key), getattr(c, key)
        assert np.all(np.abs(out - ref) <= tol(ref)), (key, np.abs(out - ref).max())


def _rms(res, lo, hi):
    e = res.q - res.q_des
    k0, k1 = int(lo * len(e)), int(hi * len(e))
    return float(np.sqrt(np.mean(e[k0:k1] ** 2)))


@pytest.mark.slow   # the full ur5/panda experiments in C
@pytest.mark.parametrize("robot,controller", CASES)
def test_experiment_runs_and_adaptation_helps(robot, controller):
    """The full experiment in C: no divergence, estimates closer to the truth than the 30 %
    initial error, and the tracking error in the last third below the same loop with the
    estimates frozen at their initial values."""
    exp = _experiment(robot, controller)
    res, metrics = run_experiment(exp, backend="c")
    assert not res.diverged, res.diverged_at
    truth = exp.model().theta_true
    rel = lambda th: np.linalg.norm(th - truth) / np.linalg.norm(truth)  # noqa: E731
    assert rel(res.theta_hat[0]) == pytest.approx(0.3)
    assert rel(res.theta_hat[-1]) < 0.25
    frozen = {"gamma": 0.0} if controller != "ekf" else {"Q2": 0.0}
    if controller == "ekf":   # no parameter uncertainty at all: P0 of theta ~ 0
        n = exp.model().n
        frozen["P0"] = [1e-4] * (2 * n) + [1e-12] * exp.model().p
    base, _ = run_experiment(_experiment(robot, controller, **frozen), backend="c")
    assert not base.diverged
    assert _rms(res, 2 / 3, 1) < 0.5 * _rms(base, 2 / 3, 1)
