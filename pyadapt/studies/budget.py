"""Size checks of an experiment before anything is allocated.

A run holds the reference on a half-step grid of the plant step (3 arrays of n per point,
2 * plant_substeps * steps + 1 points) and logs per sample (state, reference, torque and the
controller's estimates; the C backend logs the whole controller state, which for the EKF
includes P). `check_run` refuses a run whose estimate exceeds half the machine's memory
(at most 16 GiB), and values of Ts, duration and plant_substeps outside sane ranges, with a
message naming the key.
"""
from __future__ import annotations

import os

TS_MIN, TS_MAX = 1e-6, 1.0          # s
DURATION_MAX = 1e6                  # s
SUBSTEPS_MAX = 1000
MEMORY_CAP = 16 << 30


def memory_limit() -> int:
    try:
        physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError):
        physical = 4 << 30
    return int(min(physical // 2, MEMORY_CAP))


def run_bytes(n: int, nz: int, steps: int, substeps: int) -> int:
    """Peak bytes of the arrays of one run (the larger of the Python and the C backend),
    with a factor 2 for the temporaries of evaluating the reference and copying the logs."""
    grid = 2 * substeps * steps + 1
    python = 8 * (2 * 3 * n * grid + steps * (5 * n + 2 * nz))
    c = 8 * 2 * ((steps + 1) * 3 * n + steps * n + steps * (3 * n + nz))
    return max(python, c)


def _gib(b):
    return f"{b / (1 << 30):.3g} GiB"


def check_run(error, path, *, n, nz, duration, Ts, substeps):
    """Raise error(path, key, message) for an absurd run."""
    if not TS_MIN <= Ts <= TS_MAX:
        raise error(path, "Ts", f"{Ts!r} s is outside {TS_MIN:g}..{TS_MAX:g} s")
    if substeps > SUBSTEPS_MAX:
        raise error(path, "plant_substeps", f"{substeps} is more than {SUBSTEPS_MAX}")
    if duration > DURATION_MAX:
        raise error(path, "duration", f"{duration!r} s is more than {DURATION_MAX:g} s")
    steps = int(round(duration / Ts))
    need, limit = run_bytes(n, nz, steps, substeps), memory_limit()
    if need > limit:
        raise error(path, "duration", f"{duration:g} s at Ts = {Ts:g} s with plant_substeps = "
                    f"{substeps} is {steps} samples and needs about {_gib(need)} of memory "
                    f"(limit {_gib(limit)}, half of this machine's): shorten the run or "
                    "increase Ts")
