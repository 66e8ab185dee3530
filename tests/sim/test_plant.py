"""The plant interface of the closed loop (pyadapt.sim.plant): the rigid plant is what
`simulate` runs by default, and another plant (the lab twin) goes through the same loop."""
import numpy as np
import pytest

from pyadapt.controllers.craig import Craig, CraigConfig
from pyadapt.model import load_robot
from pyadapt.sim.labtwin import LabTwin, TwinConfig
from pyadapt.sim.measurement import PositionSensor
from pyadapt.sim.plant import RigidPlant
from pyadapt.sim.simulate import SimConfig, simulate
from pyadapt.trajectories import Warshaw, make_trajectory


def _craig(model):
    return Craig(model, CraigConfig(gamma=0.1, kp=36.0, kv=12.0, K1=20.0, K2=500.0))


def test_an_explicit_rigid_plant_is_the_default_loop():
    model = load_robot("carleton")
    traj = make_trajectory({"kind": "warshaw"}, 2)
    sensor = PositionSensor("quantize", bits=12)
    cfg = SimConfig(Ts=2e-3, duration=1.0, plant_substeps=2)
    default = simulate(model, _craig(model), traj, sensor, cfg)
    plant = RigidPlant(model, model.theta_true, sensor, substeps=2)
    q0 = traj.evaluate(0.0)[0]
    explicit = simulate(model, _craig(model), traj, None, cfg, plant=plant,
                        s0=plant.initial_state(q0))
    for a, b in ((default.q, explicit.q), (default.torque, explicit.torque),
                 (default.theta_hat, explicit.theta_hat)):
        np.testing.assert_array_equal(a, b)
    assert explicit.plant_log == {}


def test_the_lab_twin_runs_through_simulate_in_both_backends():
    """The twin's state, sensors and DAC through the sampled loop: Python and the C step agree,
    and the twin's own series (link angle, applied torque, mode energy) are logged."""
    model = load_robot("carleton")
    out = {}
    for backend in ("python", "c"):
        twin = LabTwin(model, TwinConfig(seed=3))
        s0 = twin.initial_state([0.01, -0.02])
        out[backend] = simulate(model, _craig(model), Warshaw(), None,
                                SimConfig(Ts=2e-3, duration=1.0, divergence_error=3.0),
                                plant=twin, s0=s0, backend=backend)
    py, c = out["python"], out["c"]
    assert not py.diverged and len(py.t) == 500
    np.testing.assert_allclose(c.torque, py.torque, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(c.q, py.q, rtol=0, atol=1e-12)
    assert set(py.plant_log) == {"q_l", "tau", "mode_energy"}
    assert np.all(np.abs(py.plant_log["tau"]) <= twin.torque_limit + 1e-12)
    # the applied torque is the DAC output: on its grid of 10 V / 4096 * 1.7 Nm/V
    lsb = twin.cfg.torque_constant * twin.dac_lsb
    np.testing.assert_allclose(py.plant_log["tau"] / lsb, np.round(py.plant_log["tau"] / lsb),
                               atol=1e-9)


@pytest.mark.parametrize("change", [{"mode": "continuous"}, {"faults": "yes"}, {"s0": None}])
def test_another_plant_is_refused_where_the_loop_cannot_drive_it(change):
    model = load_robot("carleton")
    twin = LabTwin(model)
    kwargs = dict(plant=twin, s0=twin.initial_state([0.0, 0.0]))
    cfg = SimConfig(Ts=2e-3, duration=0.1, mode=change.get("mode", "sampled"))
    if "faults" in change:
        kwargs["faults"] = (np.zeros((50, 2)), None)
    if "s0" in change:
        kwargs["s0"] = None
    with pytest.raises(ValueError, match="plant other than the rigid model"):
        simulate(model, _craig(model), Warshaw(), None, cfg, **kwargs)
