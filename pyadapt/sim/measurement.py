"""Joint position measurement models for an N-bit resolver.

Sec. 2.1 of the paper runs simulations both noise free and with "uniformly
distributed random noise to simulate the quantization error of a 12-b
resolver"; the experimental robot (Sec. 2.2) also reads its resolvers as
12-bit words.  One least significant bit is ``LSB = 2 pi / 2**bits`` rad.

Models (``kind``):

* ``"none"``     -- ``y = q``;
* ``"uniform"``  -- ``y = q + w``, ``w ~ U(-LSB/2, +LSB/2)`` independent per
  joint and per sample, drawn from a ``numpy.random.Generator`` seeded by
  the caller (the paper's simulated quantisation noise);
* ``"quantize"`` -- deterministic quantisation ``y = LSB * round(q / LSB)``.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

__all__ = ["PositionSensor", "KINDS", "resolver_lsb"]

KINDS = ("none", "uniform", "quantize")


def resolver_lsb(bits: int = 12) -> float:
    """Angular resolution ``2 pi / 2**bits`` (rad) of a ``bits``-bit resolver."""
    return 2.0 * math.pi / 2**_check_bits(bits)


def _check_bits(bits):
    if isinstance(bits, bool) or not isinstance(bits, numbers.Integral) or not 1 <= bits <= 32:
        raise ValueError(f"bits must be an integer in 1..32, got {bits!r}")
    return int(bits)


class PositionSensor:
    """Position sensor of an N-bit resolver (see the module docstring).

    Simulates the paper's "uniformly distributed random noise to simulate the
    quantization error of a 12-b resolver" (Sec. 2.1) with ``kind="uniform"``.

    Parameters
    ----------
    kind : ``"none"``, ``"uniform"`` or ``"quantize"``.
    bits : resolver resolution in bits, an integer in 1..32 (default 12).
    seed : seed of the ``numpy.random.Generator`` used by ``"uniform"``
        (anything ``numpy.random.default_rng`` accepts); the same seed
        reproduces the same noise sequence.

    Attributes
    ----------
    kind, bits, seed, lsb : the model, its resolution and ``lsb = 2 pi / 2**bits``.
    """

    def __init__(self, kind: str = "none", bits: int = 12, seed=0):
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        self.kind = kind
        self.bits = _check_bits(bits)
        self.lsb = 2.0 * math.pi / 2**self.bits
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def reset(self, seed=None) -> None:
        """Restart the random stream from ``seed``.

        ``reset()`` (no argument) restarts from the seed currently in use, so
        the noise sequence repeats; ``reset(s)`` switches to seed ``s``.
        """
        if seed is not None:
            self.seed = seed
        self._rng = np.random.default_rng(self.seed)

    def measure(self, q) -> np.ndarray:
        """Return the measured positions ``y`` (a new float array shaped like ``q``).

        ``q`` (scalar or array of joint angles, rad) is never modified.  For
        ``"uniform"`` every element gets its own independent noise sample, so
        successive calls advance the random stream.
        """
        q = np.array(q, dtype=float)  # always a copy
        if self.kind == "uniform":
            half = 0.5 * self.lsb
            return q + self._rng.uniform(-half, half, size=q.shape)
        if self.kind == "quantize":
            return self.lsb * np.round(q / self.lsb)
        return q

    def __repr__(self) -> str:
        return f"PositionSensor(kind={self.kind!r}, bits={self.bits}, seed={self.seed!r})"
