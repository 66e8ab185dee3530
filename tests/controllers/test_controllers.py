"""Reference controllers: paper equations, convergence, modes, reproducibility."""
import numpy as np
import pytest

from pyadapt.controllers.craig import Craig, CraigConfig, parameter_reset
from pyadapt.controllers.ekf import EKF, EKFConfig
from pyadapt.controllers.lee_khalil import LeeKhalil, LeeKhalilConfig, projection
from pyadapt.controllers.baselines import ComputedTorque
from pyadapt.sim.measurement import PositionSensor
from pyadapt.model import load_robot
from pyadapt.sim.simulate import SimConfig, simulate
from pyadapt.trajectories import SquareWave


@pytest.fixture(scope="module")
def planar2():
    return load_robot("planar2")


def test_projection_eq10_cases():
    a, b, d, g = np.array([1.0]), np.array([2.0]), 0.1, np.array([3.0])
    rate = lambda th, phi: projection(np.array([th]), np.array([phi]), g, a, b, d)[0]  # noqa
    assert rate(1.5, 0.7) == pytest.approx(2.1)               # interior
    assert rate(2.05, -0.7) == pytest.approx(-2.1)            # at upper bound, moving inwards
    assert rate(0.95, 0.7) == pytest.approx(2.1)              # at lower bound, moving inwards
    assert rate(2.05, 0.7) == pytest.approx(3 * (1 - 0.5) * 0.7)   # scaled outwards
    assert rate(0.95, -0.7) == pytest.approx(3 * (1 - 0.5) * -0.7)
    assert rate(2.1, 0.7) == pytest.approx(0.0)               # stops at b + delta
    assert rate(0.9, -0.7) == pytest.approx(0.0)              # stops at a - delta


def test_reset_eq16():
    lo, hi = np.array([1.0, 1.0, 1.0]), np.array([2.0, 2.0, 2.0])
    out = parameter_reset(np.array([0.85, 0.95, 2.2]), lo, hi, 0.1)
    np.testing.assert_array_equal(out, [1.0, 0.95, 2.0])


def test_forward_euler_is_on_the_boundary_and_rk4_is_stable_at_eps_equal_ts():
    """Observer error dynamics of Eqs. (11)-(12) with L1 = L2 = 1: s^2 + s/eps + 1/eps^2."""
    eps = Ts = 1e-3
    A = np.array([[-1 / eps, 1.0], [-1 / eps ** 2, 0.0]])
    z = np.linalg.eigvals(A) * Ts
    euler = np.abs(1 + z)
    rk4 = np.abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24)
    np.testing.assert_allclose(euler, 1.0, atol=1e-12)
    assert rk4.max() < 0.62   # |R(z)| = 0.614: a stable, well-damped one-step map
    # the one-step maps agree: our RK4 on the linear observer contracts at eps = Ts
    from pyadapt.integrate import rk4_step
    x = np.array([1.0, 0.0])
    for _ in range(200):
        x = rk4_step(lambda _t, v: A @ v, 0.0, x, Ts)
    assert np.abs(x).max() < 1e-30


def _decays(model, controller, mode="sampled", duration=15.0):
    traj = SquareWave(model.n, amplitude=0.0)          # regulate to q_d = 0
    res = simulate(model, controller, traj, PositionSensor("none"),
                   SimConfig(Ts=1e-3, duration=duration, mode=mode), q0=[0.2, -0.15])
    e = np.abs(res.error).max(axis=1)
    assert not res.diverged
    assert e[: 500].max() >= 0.15
    mid = len(e) // 2
    assert e[-1000:].max() < 0.5 * e[mid - 500: mid + 500].max()
    assert e[-1000:].max() < 0.1 * e[: 500].max()
    return res


@pytest.mark.parametrize("make", [
    lambda m: LeeKhalil(m, LeeKhalilConfig(), theta0=m.theta_true),
    lambda m: Craig(m, CraigConfig(), theta0=m.theta_true),
    lambda m: EKF(m, EKFConfig(P0=[1e-2] * 4 + [1e-6] * 2), theta0=m.theta_true),
], ids=["lee-khalil", "craig", "ekf"])
@pytest.mark.slow   # 60 s of RK4 closed loop each; the discrete decay tests run by default
def test_tracking_error_decays_with_true_parameters(planar2, make):
    _decays(planar2, make(planar2))


def test_computed_torque_with_true_model_tracks(planar2):
    res = simulate(planar2, ComputedTorque(planar2), SquareWave(2), PositionSensor("none"),
                   SimConfig(duration=12.0))
    assert np.abs(res.error).max() < 0.01


@pytest.mark.slow   # 100 s of closed loop in Python
def test_ekf_parameters_converge_within_2_percent_in_100s(planar2):
    res = simulate(planar2, EKF(planar2, EKFConfig()), SquareWave(2), PositionSensor("none"),
                   SimConfig(duration=100.0, mode="sampled", log_every=100))
    rel = np.abs(res.theta_hat[-1] - planar2.theta_true) / planar2.theta_true
    assert not res.diverged
    assert rel.max() < 0.02, rel
    # started 50% off
    assert np.abs(res.theta_hat[0] - planar2.theta_true).max() > 0.4


def test_ekf_covariance_stays_symmetric_positive_definite(planar2):
    ekf = EKF(planar2, EKFConfig())
    simulate(planar2, ekf, SquareWave(2), PositionSensor("uniform", seed=3), SimConfig(duration=3))
    P = ekf.estimates(ekf.z)["P"]
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0


def test_runs_are_reproducible_by_seed(planar2):
    def run(seed):
        c = LeeKhalil(planar2, LeeKhalilConfig())
        return simulate(planar2, c, SquareWave(2), PositionSensor("uniform", seed=seed),
                        SimConfig(duration=1.0))
    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a.torque, b.torque)
    np.testing.assert_array_equal(a.theta_hat, b.theta_hat)
    assert np.abs(a.torque - c.torque).max() > 1e-3


@pytest.mark.slow   # four closed loops at shrinking Ts
def test_continuous_and_sampled_modes_agree_as_ts_shrinks(planar2):
    diffs = []
    for Ts in (4e-3, 2e-3, 1e-3):
        runs = {}
        for mode in ("continuous", "sampled"):
            c = Craig(planar2, CraigConfig())
            runs[mode] = simulate(planar2, c, SquareWave(2), PositionSensor("none"),
                                  SimConfig(Ts=Ts, duration=4.0, mode=mode))
        diffs.append(np.abs(runs["continuous"].error - runs["sampled"].error).max())
    # zero-order hold: the mode difference is first order in Ts
    assert diffs[0] > diffs[1] > diffs[2]
    assert diffs[2] < 0.65 * diffs[1] and diffs[1] < 0.65 * diffs[0]
    assert diffs[2] < 2e-3


def test_lee_khalil_saturates_torque(planar2):
    c = LeeKhalil(planar2, LeeKhalilConfig(saturation=5.0))
    res = simulate(planar2, c, SquareWave(2), PositionSensor("none"), SimConfig(duration=0.5))
    assert np.abs(res.torque).max() == pytest.approx(5.0)


def test_plant_saturation_from_spec():
    carleton = load_robot("carleton")
    c = Craig(carleton, CraigConfig(kp=36.0, kv=12.0))
    res = simulate(carleton, c, SquareWave(2, amplitude=10.0), PositionSensor("none"),
                   SimConfig(duration=0.5, Ts=2e-3))
    assert np.abs(res.torque).max() == pytest.approx(8.5)


def test_non_positive_definite_estimate_recovers_instead_of_diverging(planar2):
    """theta0 outside its bounds is refused; an estimate that makes M indefinite mid-run is
    reported (PA_ERR_STATE) and the controller re-initialised, not the run stopped."""
    from pyadapt.status import PA_ERR_STATE, PA_OK
    with pytest.raises(ValueError, match="theta0"):
        Craig(planar2, CraigConfig(), theta0=[-1.0, -1.0])
    from pyadapt.controllers.base import Measurement, Reference
    c = Craig(planar2, CraigConfig())
    ref = Reference(np.zeros(2), np.zeros(2), np.zeros(2))
    c.reset(np.zeros(2), ref)
    c.z[4:] = -1.0
    statuses = []
    for _ in range(5):
        assert np.all(np.isfinite(c.step(Measurement(np.zeros(2)), ref, 1e-3)))
        statuses.append(c.last_status)
    assert statuses == [PA_ERR_STATE] + [PA_OK] * 4
    np.testing.assert_array_equal(c.z[4:], c.theta0)        # the last good parameters


@pytest.mark.parametrize("g1,g2,h", [(1e3, 1e6, 1e-3), (100.0, 2500.0, 2e-3), (20.0, 300.0, 1e-3),
                                     (0.0, 0.0, 2e-3)])
def test_observer_zoh_is_the_exact_discretisation(g1, g2, h):
    """integrate.observer_zoh against a fine RK4 integration of the observer over one sample
    (an independent algorithm: 4000 substeps) from the unit states and unit inputs; the
    zero-gain case is the double integrator's closed form."""
    from pyadapt.integrate import observer_zoh, rk4_step

    Phi, Gam = observer_zoh([g1], [g2], h)

    def flow(x0, m, u, steps=4000):
        f = lambda _t, x: np.array([x[1] + g1 * (m - x[0]), g2 * (m - x[0]) + u])  # noqa: E731
        x = np.array(x0, float)
        for _ in range(steps):
            x = rk4_step(f, 0.0, x, h / steps)
        return x

    ref_phi = np.column_stack([flow([1, 0], 0, 0), flow([0, 1], 0, 0)])
    ref_gam = np.column_stack([flow([0, 0], 1, 0), flow([0, 0], 0, 1)])
    np.testing.assert_allclose(Phi[0], ref_phi, rtol=1e-11, atol=1e-11 * np.abs(ref_phi).max())
    np.testing.assert_allclose(Gam[0], ref_gam, rtol=1e-11, atol=1e-11 * np.abs(ref_gam).max())
    if g1 == 0:
        np.testing.assert_allclose(Phi[0], [[1, h], [0, 1]])
        np.testing.assert_allclose(Gam[0], [[0, h * h / 2], [0, h]], atol=1e-18)


def test_discrete_ekf_step_is_the_information_form_update_then_the_prediction(planar2):
    """One discrete EKF step against the information form of the update,
    P+ = (P^-1 + H^T R_d^-1 H)^-1, x+ = x + P+ H^T R_d^-1 nu, followed by the prediction."""
    from pyadapt.controllers.base import Measurement, Reference

    ekf = EKF(planar2, EKFConfig(integrator="discrete"))
    n, nx, Ts = ekf.n, ekf.nx, 1e-3
    rng = np.random.default_rng(3)
    B = rng.normal(size=(nx, nx)) * 1e-2
    P = B @ B.T + np.diag(ekf.P0.diagonal())
    x = np.concatenate([[0.3, -0.2], [0.1, 0.4], planar2.theta_initial])
    y, T = np.array([0.31, -0.21]), np.array([1.0, -0.5])
    z = np.concatenate([x, P.ravel()])
    meas = Measurement(y, accept=np.ones(n, bool))
    ref = Reference(np.zeros(n), np.zeros(n), np.zeros(n))
    out = ekf.discrete_step(z, meas, ref, T, Ts)
    H = np.hstack([np.eye(n), np.zeros((n, nx - n))])
    Rd_inv = np.diag(Ts / ekf.R)
    P_up = np.linalg.inv(np.linalg.inv(P) + H.T @ Rd_inv @ H)
    x_up = x + P_up @ H.T @ Rd_inv @ (y - x[:n])
    f, F, Gw = planar2.ekf_model(x_up, T)
    Phi = np.eye(nx) + Ts * F
    P_next = Phi @ P_up @ Phi.T + Ts * Gw @ ekf.Q @ Gw.T
    np.testing.assert_allclose(out[:nx], x_up + Ts * f, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(out[nx:].reshape(nx, nx), P_next, rtol=1e-8, atol=1e-14)


@pytest.mark.parametrize("make", [
    lambda m: LeeKhalil(m, LeeKhalilConfig(integrator="discrete"), theta0=m.theta_true),
    lambda m: Craig(m, CraigConfig(integrator="discrete"), theta0=m.theta_true),
    pytest.param(lambda m: EKF(m, EKFConfig(P0=[1e-2] * 4 + [1e-6] * 2, integrator="discrete"),
                               theta0=m.theta_true), marks=pytest.mark.slow),
], ids=["lee-khalil", "craig", "ekf"])
def test_discrete_integrator_tracking_error_decays(planar2, make):
    """The discrete forms regulate like the RK4 ones (Lee-Khalil at eps = Ts, where forward
    Euler would sit on its stability boundary: the observer's discretisation is exact)."""
    _decays(planar2, make(planar2))


def test_integrator_must_be_named_and_is_for_output_feedback(planar2):
    with pytest.raises(ValueError, match="integrator must be one of 'rk4', 'discrete'"):
        Craig(planar2, CraigConfig(integrator="euler"))
    with pytest.raises(ValueError, match="output-feedback"):
        Craig(planar2, CraigConfig(integrator="discrete", full_state=True))
