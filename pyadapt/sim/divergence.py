"""Why a closed-loop run stopped: one sentence naming the joint, the threshold or the state.

`stop_reason` is checked after every sample of the Python loop; `failed_step_reason` describes
an exception of a controller or plant step; `c_stop_reason` describes a stop of the C loop,
which reports the sample but not the cause.
"""
from __future__ import annotations

import numpy as np


def _first_bad(values):
    bad = np.flatnonzero(~np.isfinite(np.asarray(values, float)))
    return int(bad[0]) if bad.size else None


def stop_reason(model, z, q, qd, q_ref, threshold) -> str | None:
    """None while the run is healthy, else what went wrong after this sample."""
    for what, values in (("position", q), ("velocity", qd)):
        i = _first_bad(values)
        if i is not None:
            return f"the plant {what} of joint {model.joints[i]!r} became non-finite ({values[i]})"
    i = _first_bad(z)
    if i is not None:
        return f"the controller state became non-finite (element {i} of {len(z)}: {z[i]})"
    err = np.abs(np.asarray(q) - np.asarray(q_ref))
    j = int(np.argmax(err))
    if err[j] > threshold:
        unit = model.units(j)[0]
        return (f"joint {model.joints[j]!r}: tracking error {err[j]:.4g} {unit} exceeded "
                f"divergence_error = {threshold:g} {unit}")
    return None


def failed_step_reason(exc) -> str:
    if isinstance(exc, np.linalg.LinAlgError):
        return f"a factorisation failed: {exc}"
    return f"the step failed: {exc}"


def _position_units(model) -> str:
    units = sorted({model.units(j)[0] for j in range(model.n)}, reverse=True)
    return " or ".join(units)   # "rad", "m" or "rad or m"


def c_stop_reason(model, q, qd, rq, tau, Z, done, steps, threshold) -> str:
    last = ""
    if done > 0:
        err = np.abs(q[done - 1] - rq[done - 1])
        j = int(np.argmax(err))
        last = (f"; at the last completed sample joint {model.joints[j]!r} had the largest "
                f"error, {err[j]:.4g} {model.units(j)[0]}")
    return (f"the C loop stopped after {done} of {steps} samples: the plant state became "
            f"non-finite or |q - q_d| exceeded divergence_error = {threshold:g} {_position_units(model)}{last} "
            "(--backend python names the cause; controller faults do not stop a run, their "
            "statuses are in metrics.json)")
