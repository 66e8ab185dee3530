"""Independent oracle: planar2 rebuilt in Pinocchio as a 2R arm with point masses at the link
tips (l = 1, m1 = theta1, m2 = theta2, no gravity: exactly Eq. (2)), compared with the generated
C kernels at seeded random states."""
import numpy as np
import pinocchio as pin  # the `pin` package, in the test extra
import pytest

from pyadapt.model import load_robot
from pyadapt.native.bindings import ModelKernels


@pytest.fixture(scope="module")
def arm():
    m = load_robot("planar2")
    m1, m2 = m.theta_true
    model = pin.Model()
    lever = np.array([1.0, 0.0, 0.0])
    j1 = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "q1")
    model.appendBodyToJoint(j1, pin.Inertia(m1, lever, np.zeros((3, 3))), pin.SE3.Identity())
    j2 = model.addJoint(j1, pin.JointModelRZ(), pin.SE3(np.eye(3), lever), "q2")
    model.appendBodyToJoint(j2, pin.Inertia(m2, lever, np.zeros((3, 3))), pin.SE3.Identity())
    model.gravity = pin.Motion.Zero()
    return m, model, model.createData(), ModelKernels("planar2")


def _states(count=60, seed=21):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield rng.uniform(-np.pi, np.pi, 2), rng.normal(0, 2, 2), rng.normal(0, 3, 2)


def _close(a, b, rel=1e-9):
    assert np.abs(a - b).max() <= rel * max(1.0, np.abs(b).max())


def test_mass_matrix_and_inverse_dynamics(arm):
    m, model, data, c = arm
    th = m.theta_true
    for q, v, a in _states():
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        _close(c.mass_matrix(q, th), M)
        tau = pin.rnea(model, data, q, v, a)
        _close(c.regressor(q, v, v, a) @ th, tau)           # Y theta = inverse dynamics


def test_coriolis_matrix(arm):
    m, model, data, c = arm
    th = m.theta_true
    for q, v, _ in _states():
        Cp = pin.computeCoriolisMatrix(model, data, q, v)
        Cc = c.coriolis_matrix(q, v, th)
        _close(Cc @ v, Cp @ v)
        Mdot = m.mass_matrix_dot(q, v, th)
        _close(Cc + Cc.T, Mdot)                              # Mdot = C + C^T, ours
        _close(Cp + Cp.T, Mdot)                              # and Pinocchio's
        _close(Cc, Cp)                                       # the same matrix here


def test_forward_dynamics_and_ekf_jacobian(arm):
    m, model, data, c = arm
    th = m.theta_true
    rng = np.random.default_rng(3)
    for q, v, _ in _states():
        tau = rng.normal(0, 2, 2)
        x = np.concatenate([q, v, th])
        f = c.ekf_f(x, tau)
        _close(f[2:4], pin.aba(model, data, q, v, tau))
        pin.computeABADerivatives(model, data, q, v, tau)
        F = c.ekf_jacobian(x, tau)
        _close(F[2:4, 0:2], data.ddq_dq)
        _close(F[2:4, 2:4], data.ddq_dv)
        Minv = pin.computeMinverse(model, data, q)
        Minv = np.triu(Minv) + np.triu(Minv, 1).T
        _close(c.ekf_noise_input(x)[2:4, 0:2], Minv)        # Eq. (21)
