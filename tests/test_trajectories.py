"""Tests for pyadapt.trajectories against independent references.

The reference for the prefilter of Eq. (4), y'' = 4 (u - y) - 4 y', is a
fixed-step RK4 integration written here, with the command signals coded
independently from their definitions in the paper (Eqs. (7)-(8)).
"""

import math

import numpy as np
import pytest

from pyadapt.trajectories import SquareWave, Trajectory, Warshaw, make_trajectory

DT = 1e-4
T_END = 30.0
N_STEPS = int(round(T_END / DT))
# Sample every 997 steps (997 is prime, so no sample falls on a switching
# instant of the square waves below, whose edges are multiples of 1 s).
SAMPLE_EVERY = 997


def rk4_prefilter(u_start, u_mid, u_end, y0=0.0):
    """Integrate y'' = 4 (u - y) - 4 y' from rest at y0 with classic RK4.

    ``u_start[i]``, ``u_mid[i]`` and ``u_end[i]`` are the input at the
    substep times t_i, t_i + dt/2 and t_i + dt of step ``i``.  Returns
    ``(idx, y, yd, ydd)`` at the sample steps ``idx`` (times idx * DT), where
    ydd uses the input right after t_i (u_start[i]).
    """
    def f(y, v, u):
        return v, 4.0 * (u - y) - 4.0 * v

    y, v = float(y0), 0.0
    idx, ys, vs, accs = [], [], [], []
    h = DT
    for i in range(N_STEPS + 1):
        if i % SAMPLE_EVERY == 0:
            idx.append(i)
            ys.append(y)
            vs.append(v)
            accs.append(f(y, v, u_start[i])[1] if i < N_STEPS else math.nan)
        if i == N_STEPS:
            break
        k1y, k1v = f(y, v, u_start[i])
        k2y, k2v = f(y + 0.5 * h * k1y, v + 0.5 * h * k1v, u_mid[i])
        k3y, k3v = f(y + 0.5 * h * k2y, v + 0.5 * h * k2v, u_mid[i])
        k4y, k4v = f(y + h * k3y, v + h * k3v, u_end[i])
        y += h / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return np.array(idx), np.array(ys), np.array(vs), np.array(accs)


def square_command(t, amplitude, period, phase):
    """+amplitude on the first half of each period (starting at t = phase), else -amplitude."""
    x = np.mod(np.asarray(t) - phase, period)
    return np.where(x < period / 2.0, amplitude, -amplitude)


def warshaw_command(t, w):
    """Eqs. (7)-(8) of the paper."""
    t = np.asarray(t, dtype=float)
    u1 = np.cos(2 * w * t) - np.cos(4 * w * t)
    u2 = (math.pi / 2.0) - 1.9 + np.sin(w * t) + np.sin(2 * w * t)
    return u1, u2


def G(w):
    """Eq. (4) evaluated at s = j w."""
    s = 1j * w
    return 4.0 / (s**2 + 4.0 * s + 4.0)


# --------------------------------------------------------------------------
# Prefilter ODE check (RK4 reference)
# --------------------------------------------------------------------------

def test_square_wave_matches_rk4():
    amplitude, period, phase = 0.7, 8.0, 3.0  # edges at 3, 7, 11, ... s
    scales = np.array([1.0, -0.5])
    traj = SquareWave(2, amplitude=amplitude, period=period, phase=phase, joints=scales)
    # The edges fall on step boundaries, so the input is constant over each
    # step: evaluate it at the step midpoint (unambiguous).
    mid = (np.arange(N_STEPS + 1) + 0.5) * DT
    u = square_command(mid, amplitude, period, phase).tolist()
    idx, y, yd, ydd = rk4_prefilter(u, u, u)
    t = idx * DT
    q, qd, qdd = traj.evaluate(t)
    for j, scale in enumerate(scales):
        np.testing.assert_allclose(q[:, j], scale * y, rtol=0, atol=1e-6)
        np.testing.assert_allclose(qd[:, j], scale * yd, rtol=0, atol=1e-6)
        np.testing.assert_allclose(qdd[:-1, j], scale * ydd[:-1], rtol=0, atol=1e-6)
    # The comparison spans several switches of both signs (edges at 3, 7, ..., 27 s).
    assert t[-1] > 27.0 and np.ptp(u) == pytest.approx(2 * amplitude)


def test_warshaw_matches_rk4():
    w = 1.257
    traj = Warshaw(omega=w)
    t0 = np.arange(N_STEPS + 1) * DT
    u_start = warshaw_command(t0, w)
    u_mid = warshaw_command(t0 + 0.5 * DT, w)
    u_end = warshaw_command(t0 + DT, w)
    idx = None
    for j in range(2):
        idx, y, yd, ydd = rk4_prefilter(
            u_start[j].tolist(), u_mid[j].tolist(), u_end[j].tolist()
        )
        q, qd, qdd = traj.evaluate(idx * DT)
        np.testing.assert_allclose(q[:, j], y, rtol=0, atol=1e-6)
        np.testing.assert_allclose(qd[:, j], yd, rtol=0, atol=1e-6)
        np.testing.assert_allclose(qdd[:-1, j], ydd[:-1], rtol=0, atol=1e-6)
    assert idx.size > 300


# --------------------------------------------------------------------------
# Derivative consistency (central finite differences)
# --------------------------------------------------------------------------

H = 1e-5


def _central_differences(traj, t):
    q_p, qd_p, _ = traj.evaluate(t + H)
    q_m, qd_m, _ = traj.evaluate(t - H)
    return (q_p - q_m) / (2 * H), (qd_p - qd_m) / (2 * H)


def test_warshaw_derivatives_consistent():
    traj = Warshaw()
    t = np.linspace(0.01, 60.0, 2001)
    _, qd, qdd = traj.evaluate(t)
    dq, dqd = _central_differences(traj, t)
    np.testing.assert_allclose(qd, dq, rtol=0, atol=1e-6)
    np.testing.assert_allclose(qdd, dqd, rtol=0, atol=1e-6)


def test_square_wave_derivatives_consistent_away_from_switches():
    traj = SquareWave(3, amplitude=1.3, period=20.0, phase=4.0, joints=[1.0, -1.0, 0.25])
    t = np.linspace(0.01, 130.0, 4001)
    edges = 4.0 + 10.0 * np.arange(-1, 14)
    t = t[np.min(np.abs(t[:, None] - edges[None, :]), axis=1) > 1e-3]
    _, qd, qdd = traj.evaluate(t)
    dq, dqd = _central_differences(traj, t)
    np.testing.assert_allclose(qd, dq, rtol=0, atol=1e-6)
    np.testing.assert_allclose(qdd, dqd, rtol=0, atol=1e-6)


def test_square_wave_velocity_continuous_acceleration_jumps_at_switch():
    amplitude = 1.0
    traj = SquareWave(1, amplitude=amplitude, period=20.0)
    eps = 1e-9
    q_l, qd_l, qdd_l = traj.evaluate(10.0 - eps)
    q_r, qd_r, qdd_r = traj.evaluate(10.0 + eps)
    assert abs(q_r[0] - q_l[0]) < 1e-8
    assert abs(qd_r[0] - qd_l[0]) < 1e-7
    # The command drops by 2 A at t = 10 s, so y'' drops by 4 * 2 A.
    assert qdd_r[0] - qdd_l[0] == pytest.approx(-8.0 * amplitude, abs=1e-6)


# --------------------------------------------------------------------------
# Initial conditions
# --------------------------------------------------------------------------

@pytest.mark.parametrize("amplitude", [1.0, 0.3, -2.0])
def test_square_wave_initial_conditions(amplitude):
    traj = SquareWave(2, amplitude=amplitude)
    q, qd, qdd = traj.evaluate(0.0)
    np.testing.assert_array_equal(q, 0.0)
    np.testing.assert_array_equal(qd, 0.0)
    np.testing.assert_allclose(qdd, 4.0 * amplitude, rtol=1e-12)
    _, _, qdd_plus = traj.evaluate(1e-9)
    np.testing.assert_allclose(qdd_plus, 4.0 * amplitude, rtol=1e-7)


def test_square_wave_paper_values():
    """Sec. 2.1: +/-1 rad, 20 s; the step response 1 - (1 + 2t) e^{-2t} holds until t = 10 s."""
    traj = SquareWave(2)
    t = np.array([0.5, 1.0, 3.0, 9.9])
    q, qd, qdd = traj.evaluate(t)
    e = np.exp(-2 * t)
    np.testing.assert_allclose(q, np.tile(1 - (1 + 2 * t) * e, (2, 1)).T, atol=1e-14)
    np.testing.assert_allclose(qd, np.tile(4 * t * e, (2, 1)).T, atol=1e-14)
    np.testing.assert_allclose(qdd, np.tile(4 * (1 - 2 * t) * e, (2, 1)).T, atol=1e-14)


def test_square_wave_phase_delays_the_wave():
    # phase = 5 s delays the wave: -A on [0, 5), +A from t = 5 s.
    traj = SquareWave(1, amplitude=1.0, period=20.0, phase=5.0)
    _, _, qdd0 = traj.evaluate(0.0)
    assert qdd0[0] == pytest.approx(-4.0)
    t = np.array([1.0, 4.0])
    q, _, _ = traj.evaluate(t)
    np.testing.assert_allclose(q[:, 0], -(1 - (1 + 2 * t) * np.exp(-2 * t)), atol=1e-14)


def test_square_wave_periodic_after_transient_long_horizon():
    traj = SquareWave(1, amplitude=1.0, period=20.0)
    t = np.linspace(200.0, 220.0, 501)
    a = traj.evaluate(t)
    b = traj.evaluate(t + 20.0)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    # Just before a switch the output has settled to the command.
    q, _, _ = traj.evaluate(np.array([299.999, 309.999]))
    np.testing.assert_allclose(q[:, 0], [-1.0, 1.0], atol=1e-10)


def test_warshaw_initial_conditions():
    w = 1.257
    traj = Warshaw(omega=w)
    q, qd, qdd = traj.evaluate(0.0)
    np.testing.assert_array_equal(q, 0.0)
    np.testing.assert_array_equal(qd, 0.0)
    u1, u2 = warshaw_command(0.0, w)
    np.testing.assert_allclose(qdd, 4.0 * np.array([u1, u2]), atol=1e-12)


def test_initial_rest_output_y0():
    """Starting at rest at y0 adds exactly y0 (1 + 2t) e^{-2t} (zero-input response)."""
    y0 = np.array([0.1, -0.2])
    t = np.linspace(0.0, 12.0, 97)
    for base, shifted in [
        (Warshaw(), Warshaw(y0=y0)),
        (SquareWave(2, joints=[1.0, -1.0]), SquareWave(2, joints=[1.0, -1.0], y0=y0)),
    ]:
        q0, qd0, qdd0 = base.evaluate(t)
        q1, qd1, qdd1 = shifted.evaluate(t)
        e = np.exp(-2 * t)[:, None]
        np.testing.assert_allclose(q1 - q0, y0 * (1 + 2 * t[:, None]) * e, atol=1e-13)
        np.testing.assert_allclose(qd1 - qd0, y0 * (-4 * t[:, None]) * e, atol=1e-13)
        np.testing.assert_allclose(qdd1 - qdd0, y0 * (8 * t[:, None] - 4) * e, atol=1e-13)
        np.testing.assert_allclose(shifted.evaluate(0.0)[0], y0, atol=0)


# --------------------------------------------------------------------------
# Warshaw steady state
# --------------------------------------------------------------------------

def test_warshaw_steady_state_formula():
    w = 1.257
    traj = Warshaw(omega=w)
    t = np.linspace(10.0, 80.0, 3001)
    q, qd, qdd = traj.evaluate(t)
    # Independent steady state: each component u = Re(a e^{j k w t}) maps to
    # Re(a G(j k w) e^{j k w t}); the constant passes with G(0) = 1.
    def ss(terms, const=0.0):
        y = np.full(t.shape, const, dtype=complex)
        yd = np.zeros(t.shape, dtype=complex)
        ydd = np.zeros(t.shape, dtype=complex)
        for a, k in terms:
            s = 1j * k * w
            z = a * G(k * w) * np.exp(s * t)
            y += z
            yd += s * z
            ydd += s**2 * z
        return y.real, yd.real, ydd.real

    ref1 = ss([(1.0, 2), (-1.0, 4)])
    ref2 = ss([(-1j, 1), (-1j, 2)], const=math.pi / 2 - 1.9)
    for j, ref in enumerate((ref1, ref2)):
        for got, exp in zip((q[:, j], qd[:, j], qdd[:, j]), ref):
            np.testing.assert_allclose(got, exp, rtol=0, atol=1e-6)


def test_warshaw_steady_state_gain_and_phase_by_fit():
    """Least-squares fit of each frequency component; compare |G(jw)|, arg G(jw)."""
    w = 1.257
    traj = Warshaw(omega=w)
    t = np.linspace(12.0, 62.0, 5001)
    q, _, _ = traj.evaluate(t)
    basis = [np.ones_like(t)]
    for k in (1, 2, 4):
        basis += [np.cos(k * w * t), np.sin(k * w * t)]
    A = np.stack(basis, axis=1)
    coef, *_ = np.linalg.lstsq(A, q, rcond=None)
    assert np.max(np.abs(A @ coef - q)) < 1e-7
    c = {k: coef[1 + 2 * i] for i, k in enumerate((1, 2, 4))}
    s = {k: coef[2 + 2 * i] for i, k in enumerate((1, 2, 4))}

    def amp_phase_cos(a, b):  # a cos x + b sin x = R cos(x + phi)
        return math.hypot(a, b), math.atan2(-b, a)

    def amp_phase_sin(a, b):  # a cos x + b sin x = R sin(x + phi)
        return math.hypot(a, b), math.atan2(a, b)

    # Joint 1: cos(2wt) - cos(4wt).
    R, phi = amp_phase_cos(c[2][0], s[2][0])
    assert R == pytest.approx(abs(G(2 * w)), abs=1e-7)
    assert phi == pytest.approx(np.angle(G(2 * w)), abs=1e-6)
    R, phi = amp_phase_cos(-c[4][0], -s[4][0])
    assert R == pytest.approx(abs(G(4 * w)), abs=1e-7)
    assert phi == pytest.approx(np.angle(G(4 * w)), abs=1e-6)
    assert abs(c[1][0]) < 1e-7 and abs(s[1][0]) < 1e-7 and abs(coef[0][0]) < 1e-7
    # Joint 2: pi/2 - 1.9 + sin(wt) + sin(2wt).
    assert coef[0][1] == pytest.approx(math.pi / 2 - 1.9, abs=1e-7)
    for k in (1, 2):
        R, phi = amp_phase_sin(c[k][1], s[k][1])
        assert R == pytest.approx(abs(G(k * w)), abs=1e-7)
        assert phi == pytest.approx(np.angle(G(k * w)), abs=1e-6)
    assert abs(c[4][1]) < 1e-7 and abs(s[4][1]) < 1e-7
    # Sanity on the filter itself: critically damped, -90 deg at w_n = 2 rad/s.
    assert np.angle(G(2.0)) == pytest.approx(-math.pi / 2)
    assert abs(G(2.0)) == pytest.approx(0.5)


# --------------------------------------------------------------------------
# Shapes, vectorisation, factory
# --------------------------------------------------------------------------

@pytest.mark.parametrize(
    "traj", [SquareWave(3, amplitude=0.5, period=6.0, phase=1.0), Warshaw()], ids=["square", "warshaw"]
)
def test_vectorised_matches_scalar_and_shapes(traj):
    assert isinstance(traj, Trajectory)
    n = traj.n
    t = np.array([0.0, 0.37, 2.5, 7.77, 30.1, 250.3])
    vec = traj.evaluate(t)
    for arr in vec:
        assert arr.shape == (t.size, n)
    for i, ti in enumerate(t):
        for form in (float(ti), np.float64(ti), np.array(ti)):
            sc = traj.evaluate(form)
            for a, b in zip(sc, vec):
                assert a.shape == (n,)
                np.testing.assert_allclose(a, b[i], rtol=0, atol=1e-12)
    lst = traj.evaluate(list(t))
    for a, b in zip(lst, vec):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError):
        traj.evaluate(np.zeros((2, 2)))


def test_large_vectorised_evaluation_is_consistent():
    traj = SquareWave(2, joints=[1.0, 2.0])
    t = np.linspace(0.0, 300.0, 300001)  # evaluated in several chunks
    q, qd, qdd = traj.evaluate(t)
    for i in (0, 12345, 150000, 299999, 300000):
        a = traj.evaluate(t[i])
        np.testing.assert_allclose(q[i], a[0], atol=1e-12)
        np.testing.assert_allclose(qd[i], a[1], atol=1e-12)
        np.testing.assert_allclose(qdd[i], a[2], atol=1e-12)
    np.testing.assert_allclose(q[:, 1], 2.0 * q[:, 0], atol=1e-12)
    assert np.max(np.abs(q)) <= 1.0 * 2.0 * 1.0 + 1e-9


def test_make_trajectory():
    sq = make_trajectory({"kind": "square", "amplitude": 1.0, "period": 20.0}, 2)
    assert isinstance(sq, SquareWave) and sq.n == 2
    ref = SquareWave(2, amplitude=1.0, period=20.0)
    t = np.linspace(0, 40, 11)
    np.testing.assert_array_equal(sq.evaluate(t)[0], ref.evaluate(t)[0])
    wa = make_trajectory({"kind": "warshaw", "omega": 1.257}, 2)
    assert isinstance(wa, Warshaw) and wa.n == 2 and wa.omega == 1.257
    assert isinstance(make_trajectory({"kind": "warshaw"}, 2), Warshaw)


@pytest.mark.parametrize(
    "cfg, n, word",
    [
        ({"kind": "sine"}, 2, "kind"),
        ({"amplitude": 1.0}, 2, "kind"),
        ({"kind": "square", "amplitud": 1.0}, 2, "amplitud"),
        ({"kind": "warshaw", "period": 20.0}, 2, "period"),
        ({"kind": "warshaw"}, 3, "n"),
        ({"kind": "square", "period": -1.0}, 2, "period"),
        ({"kind": "square", "joints": [1.0, 1.0, 1.0]}, 2, "joints"),
    ],
)
def test_make_trajectory_rejects_bad_config(cfg, n, word):
    with pytest.raises(ValueError, match=word):
        make_trajectory(cfg, n)
