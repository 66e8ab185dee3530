"""Status codes of the controller steps, read from the C runtime's csrc/pa_status.h (one source).

``STATUS_NAMES[code]`` is the name (``"PA_OK"``, ``"PA_WARN_OUTLIER"`` ...); the module also
exposes each code as a constant (``status.PA_OK``). The rules for the torque and the state under
each status are in csrc/pa_step.h and `pyadapt.controllers.base`, identical in C and Python.
"""
from __future__ import annotations

import re

from pyadapt.paths import CSRC

HEADER = CSRC / "pa_status.h"
_DEFINE = re.compile(r"^#define (PA_[A-Z_]+) (\d+)\b", re.M)

STATUS_CODES = {name: int(code) for name, code in _DEFINE.findall(HEADER.read_text())}
STATUS_NAMES = {code: name for name, code in STATUS_CODES.items()}
globals().update(STATUS_CODES)

PA_OK: int
PA_ERR_CONFIG: int
PA_ERR_INPUT: int
PA_ERR_STATE: int
PA_WARN_COVARIANCE: int
PA_WARN_OUTLIER: int


def status_counts(statuses) -> dict:
    """{status name: count} of a sequence of step statuses (every name present, 0 if absent)."""
    import numpy as np

    values, counts = np.unique(np.asarray(statuses, dtype=int), return_counts=True)
    out = {name: 0 for code, name in sorted(STATUS_NAMES.items()) if name != "PA_ERR_CONFIG"}
    for v, c in zip(values, counts):
        out[STATUS_NAMES.get(int(v), f"status {int(v)}")] = int(c)
    return out
