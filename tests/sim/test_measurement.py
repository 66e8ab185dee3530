"""Tests for pyadapt.sim.measurement (N-bit resolver position models)."""

import math

import numpy as np
import pytest

from pyadapt.sim.measurement import PositionSensor, resolver_lsb

N_SAMPLES = 200_000
Z = 5.0  # tolerance in standard errors (fixed seeds: deterministic anyway)


def test_lsb_values():
    assert PositionSensor().lsb == 2 * math.pi / 4096
    assert PositionSensor("uniform").lsb == 2 * math.pi / 4096
    assert PositionSensor(bits=12).bits == 12
    assert PositionSensor(bits=1).lsb == math.pi
    assert PositionSensor(bits=16).lsb == 2 * math.pi / 65536
    assert resolver_lsb(12) == 2 * math.pi / 4096


def test_none_is_identity_copy():
    q = np.array([0.1, -2.3, 4.0])
    q_orig = q.copy()
    y = PositionSensor("none").measure(q)
    np.testing.assert_array_equal(y, q)
    assert y is not q and not np.shares_memory(y, q)
    y[0] = 99.0
    np.testing.assert_array_equal(q, q_orig)


@pytest.mark.parametrize("kind", ["none", "uniform", "quantize"])
def test_input_never_mutated_and_shape_kept(kind):
    sensor = PositionSensor(kind, seed=3)
    q = np.linspace(-3.0, 3.0, 14).reshape(7, 2)
    q_orig = q.copy()
    y = sensor.measure(q)
    np.testing.assert_array_equal(q, q_orig)
    assert y.shape == q.shape and y.dtype == float
    assert not np.shares_memory(y, q)
    assert sensor.measure(0.5).shape == ()
    assert sensor.measure([0.1, 0.2]).shape == (2,)


def test_uniform_noise_statistics():
    sensor = PositionSensor("uniform", bits=12, seed=12345)
    lsb = sensor.lsb
    q = np.full((N_SAMPLES // 2, 2), [0.7, -1.9])
    w = sensor.measure(q) - q  # (100k samples) x (2 joints) = 200k noise values
    flat = w.ravel()
    n = flat.size
    assert n == N_SAMPLES
    # Support: within +/- LSB/2 (small slack for the rounding of q + w - q),
    # and the whole interval is covered.
    assert np.all(np.abs(flat) <= lsb / 2 * (1 + 1e-9))
    assert flat.max() > lsb / 2 * (1 - 1e-3) and flat.min() < -lsb / 2 * (1 - 1e-3)
    # Mean: Var(w) = LSB^2/12, so the standard error of the mean is LSB/sqrt(12 n).
    assert abs(flat.mean()) < Z * lsb / math.sqrt(12 * n)
    # Variance: Var(w^2) = E[w^4] - E[w^2]^2 = LSB^4/80 - LSB^4/144 = LSB^4/180,
    # so the standard error of the sample variance is LSB^2 / sqrt(180 n).
    assert abs(flat.var() - lsb**2 / 12) < Z * lsb**2 / math.sqrt(180 * n)
    # Histogram: each of 10 equal bins holds p = 0.1 of the mass (binomial SE).
    counts, _ = np.histogram(flat, bins=10, range=(-lsb / 2, lsb / 2))
    assert counts.sum() == n
    assert np.all(np.abs(counts - 0.1 * n) < Z * math.sqrt(n * 0.1 * 0.9))
    # Independence between joints and between successive samples:
    # the correlation coefficient of independent samples has SE ~ 1/sqrt(m).
    m = w.shape[0]
    assert abs(np.corrcoef(w[:, 0], w[:, 1])[0, 1]) < Z / math.sqrt(m)
    assert abs(np.corrcoef(w[:-1, 0], w[1:, 0])[0, 1]) < Z / math.sqrt(m)


def test_uniform_noise_independent_of_input_value():
    sensor = PositionSensor("uniform", seed=7)
    q = np.linspace(-10.0, 10.0, 1001)
    w = sensor.measure(q) - q
    assert np.all(np.abs(w) <= sensor.lsb / 2 * (1 + 1e-6))
    assert np.unique(w).size > 990  # not a deterministic function of the lattice


def test_same_seed_same_sequence_different_seed_differs():
    q = np.zeros((50, 2))
    a = PositionSensor("uniform", seed=42)
    b = PositionSensor("uniform", seed=42)
    c = PositionSensor("uniform", seed=43)
    seq_a = [a.measure(q) for _ in range(3)]
    seq_b = [b.measure(q) for _ in range(3)]
    seq_c = [c.measure(q) for _ in range(3)]
    for x, y in zip(seq_a, seq_b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(seq_a[0], seq_a[1])  # the stream advances
    assert all(not np.array_equal(x, z) for x, z in zip(seq_a, seq_c))


def test_reset_restarts_stream():
    q = np.zeros(20)
    s = PositionSensor("uniform", seed=1)
    first = s.measure(q)
    s.measure(q)
    s.reset()
    np.testing.assert_array_equal(s.measure(q), first)
    s.reset(9)
    np.testing.assert_array_equal(s.measure(q), PositionSensor("uniform", seed=9).measure(q))
    assert s.seed == 9
    s.reset(1)
    np.testing.assert_array_equal(s.measure(q), first)


def test_quantize_exact_multiples_within_half_lsb():
    sensor = PositionSensor("quantize", bits=12)
    lsb = sensor.lsb
    rng = np.random.default_rng(0)
    q = rng.uniform(-7.0, 7.0, size=(10_000, 2))
    y = sensor.measure(q)
    k = y / lsb
    np.testing.assert_allclose(k, np.round(k), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(y, lsb * np.round(k))  # exact lattice points
    assert np.all(np.abs(y - q) <= lsb / 2 * (1 + 1e-9))
    # Deterministic and idempotent.
    np.testing.assert_array_equal(sensor.measure(q), y)
    np.testing.assert_array_equal(sensor.measure(y), y)
    # Specific values: nearest lattice point.
    got = sensor.measure(np.array([0.0, 0.4, 0.6, -1.6, 2048.3]) * lsb)
    np.testing.assert_array_equal(got, np.array([0.0, 0.0, 1.0, -2.0, 2048.0]) * lsb)


@pytest.mark.parametrize("kind", ["gauss", "", None, "Uniform"])
def test_invalid_kind(kind):
    with pytest.raises(ValueError, match="kind"):
        PositionSensor(kind=kind)


@pytest.mark.parametrize("bits", [0, 33, -12, 12.0, 12.5, True, "12", None])
def test_invalid_bits(bits):
    with pytest.raises(ValueError, match="bits"):
        PositionSensor("uniform", bits=bits)
    with pytest.raises(ValueError, match="bits"):
        resolver_lsb(bits)


def test_numpy_integer_bits_accepted():
    assert PositionSensor(bits=np.int64(10)).lsb == 2 * math.pi / 1024
