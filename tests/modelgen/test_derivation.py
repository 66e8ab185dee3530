"""Derivation tests: the paper's equations and physics identities at seeded random states."""
import numpy as np
import pytest
import sympy as sp

import modelgen
from conftest import perturbed_theta, random_states
from pyadapt.model import ROBOTS_DIR, load_robot

cos, sin = sp.cos, sp.sin


def _derive(name):
    return modelgen.derive(modelgen.load_spec(ROBOTS_DIR / f"{name}.toml"))


def _zero(mat):
    return all(sp.simplify(e) == 0 for e in mat)


def test_planar2_mass_matrix_is_eq2_and_c_qd_is_eq3():
    d = _derive("planar2")
    q1, q2 = d.q
    qd1, qd2 = d.qd
    t1, t2 = d.theta
    eq2 = sp.Matrix([[t1 + 2 * t2 + 2 * t2 * cos(q2), t2 + t2 * cos(q2)],
                     [t2 + t2 * cos(q2), t2]])
    eq3 = sp.Matrix([[-2 * t2 * qd2 * sin(q2), -t2 * qd2 * sin(q2)],
                     [t2 * qd1 * sin(q2), 0]])
    qd = sp.Matrix(d.qd)
    assert _zero(d.M - eq2)
    assert _zero(d.C * qd - eq3 * qd)
    # Eq. (3) itself is not the Christoffel matrix ...
    assert not _zero(d.C - eq3)
    # ... and only the Christoffel form makes Mdot - 2C skew-symmetric
    mdot = d.M.diff(q1) * qd1 + d.M.diff(q2) * qd2
    assert _zero((mdot - 2 * d.C) + (mdot - 2 * d.C).T)
    assert not _zero((mdot - 2 * eq3) + (mdot - 2 * eq3).T)
    assert d.G == sp.zeros(2, 1)


def test_carleton_matches_eqs_5_and_6():
    d = _derive("carleton")
    q1, q2 = d.q
    qd1, qd2 = d.qd
    t1, t2, t3 = d.theta
    eq5 = sp.Matrix([[t1, t3 * cos(q1 - q2)], [t3 * cos(q1 - q2), t2]])
    eq6 = sp.Matrix([[0, t3 * qd2 * sin(q1 - q2)], [-t3 * qd1 * sin(q1 - q2), 0]])
    assert _zero(d.M - eq5)
    assert _zero(d.C - eq6)


def test_regressor_identity(robot):
    rng = np.random.default_rng(7)
    for q, qd, v, a in random_states(robot, 120, seed=1):
        theta = robot.theta_true * rng.uniform(0.5, 2.0, robot.p)
        lhs = robot.regressor(q, qd, v, a) @ theta
        rhs = (robot.mass_matrix(q, theta) @ a + robot.coriolis_matrix(q, qd, theta) @ v
               + robot.gravity(q, theta) + robot.friction(qd, theta))
        np.testing.assert_allclose(lhs, rhs, rtol=1e-12, atol=1e-12)


def test_mdot_minus_2c_is_skew(robot):
    h = 1e-6
    th = robot.theta_true
    for q, qd, _, _ in random_states(robot, 120, seed=2):
        # Mdot by differentiating M along qd (central difference), independent of the derivation
        mdot = (robot.mass_matrix(q + h * qd, th) - robot.mass_matrix(q - h * qd, th)) / (2 * h)
        N = mdot - 2 * robot.coriolis_matrix(q, qd, th)
        scale = max(1.0, np.abs(mdot).max())
        assert np.abs(N + N.T).max() < 1e-7 * scale
        # and N is not trivially zero: the check can fail
        assert np.abs(mdot).max() > 0 or np.allclose(qd, 0)


def test_mass_matrix_positive_definite_and_symmetric(robot):
    for q, _, _, _ in random_states(robot, 200, seed=3):
        M = robot.mass_matrix(q, robot.theta_true)
        np.testing.assert_array_equal(M, M.T)
        ev = np.linalg.eigvalsh(M)
        assert ev.min() > 1e-3 * ev.max() > 0   # well conditioned, not just positive


def test_ekf_jacobian_matches_central_differences(robot):
    rng = np.random.default_rng(4)
    for q, qd, _, _ in random_states(robot, 100, seed=5):
        x = np.concatenate([q, qd, perturbed_theta(robot, rng, q)])
        tau = rng.normal(0, 2, robot.n)
        F = robot.ekf_jacobian(x, tau)
        Ffd = np.zeros_like(F)
        theta_scale = np.abs(x[2 * robot.n:]).max()
        for j in range(x.size):
            # parameters: a step relative to their own size (so101's base parameters are
            # 1e-7..1e-2: a step of 1e-6 is larger than some of them)
            h = 1e-6 * (max(1.0, abs(x[j])) if j < 2 * robot.n
                        else max(abs(x[j]), 1e-3 * theta_scale))
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            Ffd[:, j] = (robot.ekf_f(xp, tau) - robot.ekf_f(xm, tau)) / (2 * h)
        assert np.abs(F - Ffd).max() <= 1e-6 * max(1.0, np.abs(F).max())


def test_ekf_f_is_eq18_19_and_noise_input_is_eq21(robot):
    n, p = robot.n, robot.p
    rng = np.random.default_rng(6)
    for q, qd, _, _ in random_states(robot, 100, seed=8):
        th = robot.theta_true
        x = np.concatenate([q, qd, th])
        tau = rng.normal(0, 2, n)
        M = robot.mass_matrix(q, th)
        Minv = np.linalg.inv(M)
        f = robot.ekf_f(x, tau)
        np.testing.assert_allclose(f[:n], qd)
        qdd = Minv @ (tau - robot.coriolis_matrix(q, qd, th) @ qd - robot.gravity(q, th)
                      - robot.friction(qd, th))
        np.testing.assert_allclose(f[n:2 * n], qdd, rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(f[2 * n:], 0)
        expected = np.block([[np.zeros((n, n)), np.zeros((n, p))],
                             [Minv, np.zeros((n, p))],
                             [np.zeros((p, n)), np.eye(p)]])
        np.testing.assert_allclose(robot.ekf_noise_input(x), expected, rtol=1e-10, atol=1e-12)


def test_nonlinear_mass_matrix_is_rejected(tmp_path):
    text = (ROBOTS_DIR / "planar2.toml").read_text().replace(
        '"theta2"],\n]', '"theta2*theta1"],\n]')
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(modelgen.SpecError, match=r"mass_matrix\[1\]\[1\].*not linear"):
        modelgen.derive(modelgen.load_spec(path))


def test_gravity_from_potential(tmp_path):
    """A vertical pendulum pair with V linear in theta: G = dV/dq, and Y theta includes G."""
    path = tmp_path / "pend.toml"
    path.write_text('''
name = "pend"
joints = ["q1"]
[constants]
g0 = 9.81
[model]
kind = "mass-matrix"
mass_matrix = [["ml2"]]
potential = "-ml*g0*cos(q1)"
[parameters.ml2]
true = 2.0
initial = 1.0
bounds = [0.1, 5]
[parameters.ml]
true = 1.0
initial = 1.0
bounds = [0.1, 5]
''')
    d = modelgen.derive(modelgen.load_spec(path))
    ml = d.theta[1]
    assert sp.simplify(d.G[0] - 9.81 * ml * sp.sin(d.q[0])) == 0
    m = load_robot(str(path))
    assert m.regressor([0.3], [0.0], [0.0], [0.0]) @ m.theta_true == pytest.approx(
        [9.81 * np.sin(0.3)])
