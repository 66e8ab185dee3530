"""Payload scenarios: a point mass picked up by the plant (never told to the controller).

A point mass mp at offset r in the frame of the body moved by joint `link` (the frame its
standard parameters are expressed in: the URDF child link frame, or DH frame i of a DH table)
changes that body's standard parameters about the frame origin by

    m += mp,   (mx, my, mz) += mp r,   I += mp (|r|^2 I3 - r r^T)

`payload_delta` maps that change into the model's theta: one entry per slot for "standard" (and
"physical") sets, through the grouping coefficients theta_b = sum c * slot for "base" sets, and
for a "list" of slots only when every changed slot that moves the dynamics is listed. Robots
without link data (the symbolic kinds) have no such mapping.

The plant runs at theta before `switch_step(time, Ts)` and at theta + delta from that sample on
(`simulate(..., theta_switch=(k, theta_after))`, both backends). `payload_metrics` gives
metrics.json's `payload` block.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from modelgen.chain import pi_from_inertial

RECOVERY_FACTOR = 2.0     # recovered: the error is back within this multiple of the pre-payload error
RECOVERY_WINDOW = 0.5     # s, running max that smooths the error's zero crossings
PRE_WINDOW = 2.0          # s before the payload over which the reference error is taken


class PayloadError(ValueError):
    """A payload the model cannot carry; `key` names the [payload] entry at fault."""

    def __init__(self, key, what):
        self.key = key
        super().__init__(what)


@dataclass(frozen=True)
class Payload:
    link: str                 # joint name (model.joints) of the body that carries it
    mass: float               # kg
    offset: tuple             # m, in that body's frame
    time: float               # s, the plant carries it from the first sample at or after this


def point_mass_parameters(mass, offset) -> np.ndarray:
    """The 10 standard parameters [m, mx, my, mz, ixx, ixy, iyy, ixz, iyz, izz] of a point mass
    at `offset`, inertia about the frame origin."""
    return pi_from_inertial(mass, offset, np.zeros((3, 3)))     # no inertia about its centre


def supported(model) -> bool:
    """A payload needs link inertias: serial and URDF robots (symbolic kinds have none)."""
    return getattr(model.spec, "parameter_set", None) is not None


def _pset(model):
    pset = getattr(model.spec, "parameter_set", None)
    if not supported(model):
        raise PayloadError(None, f"robot {model.name!r} is of kind {model.spec.kind!r}: its "
                           f"parameters are symbolic, with no link inertias to add a payload to "
                           f"(payloads need kind 'serial' or 'urdf')")
    return pset


def _affects_dynamics(pset, names):
    """Which of the slots `names` have a non-zero column in the standard regressor (the rest
    do not move the dynamics: e.g. the first body's inertia off its joint axis)."""
    from modelgen.params import sampled_regressor

    W = sampled_regressor(pset.chain, pset.extras)
    norms = np.linalg.norm(W, axis=0)
    scale = norms.max() if norms.size else 1.0
    index = {s.name(pset.chain): j for j, s in enumerate(pset.slots)}
    return {nm: bool(norms[index[nm]] > 1e-12 * scale) for nm in names}


def payload_delta(model, link, mass, offset) -> np.ndarray:
    """The change of the model's theta when the body moved by joint `link` carries a point
    `mass` at `offset` (module docstring). Raises PayloadError naming the key at fault."""
    pset = _pset(model)
    if link not in model.joints:
        raise PayloadError("link", f"no joint {link!r} (expected one of {', '.join(model.joints)})")
    body = model.joints.index(link)
    from modelgen.chain import STANDARD_NAMES

    change = {f"{pset.chain.bodies[body].joint}_{q}": v
              for q, v in zip(STANDARD_NAMES, point_mass_parameters(mass, offset)) if v != 0.0}
    if pset.mode in ("standard", "physical"):   # theta is the slot vector itself
        slot_names = [s.name(pset.chain) for s in pset.slots]
        delta = np.zeros(len(slot_names))
        for nm, v in change.items():
            delta[slot_names.index(nm)] = v
        return delta
    delta = np.array([sum(c * change.get(s, 0.0) for c, s in terms) for terms in pset.groups])
    if pset.mode == "list":
        listed = {s for terms in pset.groups for _, s in terms}
        missing = [nm for nm in change if nm not in listed]
        moving = _affects_dynamics(pset, missing) if missing else {}
        bad = [nm for nm in missing if moving[nm]]
        if bad:
            raise PayloadError("link", f"the payload changes {', '.join(bad)}, which the model "
                               f"holds fixed (not in model.parameters): the plant cannot carry "
                               f"it in this parameter set")
    return delta


def switch_step(time, Ts) -> int:
    """The first sample k with k Ts >= time (1e-9 of a sample absorbs the rounding of time / Ts)."""
    return max(0, int(math.ceil(time / Ts - 1e-9)))


def _mass_index(model, link):
    """The theta entry that is exactly the carrying body's mass (standard, physical or a list
    holding it), else None."""
    pset = getattr(model.spec, "parameter_set", None)
    if pset is None:
        return None
    slot = f"{link}_m"
    for k, terms in enumerate(pset.groups):
        if len(terms) == 1 and terms[0][1] == slot and terms[0][0] == 1.0:
            return k
    return None


def payload_metrics(result, payload: Payload, model, theta_before=None,
                    window=RECOVERY_WINDOW, factor=RECOVERY_FACTOR, pre=PRE_WINDOW) -> dict:
    """metrics.json's `payload` block of one run.

    e(t) = max over joints of |q - q_d|, smoothed by its running max over the trailing `window`
    s; pre_payload_error = max e over the `pre` s before the payload; payload_recovery_time =
    the time from the payload until the smoothed error is back within `factor` x that and stays
    there to the end of the run (0: it never left; None: it does not come back, or the run
    diverged or has no sample before the payload). estimated_payload_mass = the final estimate
    of the carrying body's mass minus the plant's mass before the payload, when that mass is a
    theta entry of its own (None otherwise, e.g. base parameters)."""
    t = np.asarray(result.t, float)
    e = np.abs(np.asarray(result.error, float)).max(axis=1) if len(t) else np.zeros(0)
    dt = float(result.Ts)
    w = max(1, int(round(window / dt)))
    padded = np.concatenate([np.full(w - 1, e[0] if len(e) else 0.0), e])
    smooth = np.lib.stride_tricks.sliding_window_view(padded, w).max(axis=1) if len(e) else e
    before = (t >= payload.time - pre - 1e-12) & (t < payload.time - 1e-12)
    after = t >= payload.time - 1e-12
    pre_err = float(e[before].max()) if before.any() else None
    recovery = None
    if pre_err is not None and after.any() and not result.diverged:
        bound = factor * pre_err
        idx = np.nonzero(after)[0]
        bad = idx[smooth[idx] > bound]
        if bad.size == 0:
            recovery = 0.0
        elif bad[-1] + 1 < len(t):
            recovery = float(t[bad[-1] + 1] - payload.time)
    theta0 = model.theta_true if theta_before is None else np.asarray(theta_before, float)
    k = _mass_index(model, payload.link)
    th = np.asarray(result.theta_hat)
    est = float(th[-1][k] - theta0[k]) if k is not None and th.size else None
    return {
        "link": payload.link, "mass": float(payload.mass),
        "offset": [float(v) for v in payload.offset], "time": float(payload.time),
        "pre_payload_error": pre_err,
        "peak_error_after_payload": float(e[after].max()) if after.any() else None,
        "payload_recovery_time": recovery,
        "estimated_payload_mass": est,
    }
