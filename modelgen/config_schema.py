"""The controller configs' fields, one table per controller: the C struct and its documented
header (`<name>_control.h`, modelgen.emit_control), the experiment-file range checks
(pyadapt.studies.experiment) and a test that every `*_init` rejects what the table calls invalid.

Per field: its C name (the Python config and the experiment file's [params] key where they
have it), its size (N joints, P parameters, NX = 2N + P, or a scalar), unit, the valid range
`*_init` enforces ("> 0", ">= 0", or "" for fields checked elsewhere or not at all), a typical
value (the paper's, or where the robot's model-based value comes from) and what it is.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Field:
    name: str
    size: str          # "N", "P", "NX", "" (a real scalar), "long" or "int"
    unit: str
    valid: str         # "> 0" or ">= 0" (every element, finite), "" otherwise
    typical: str
    doc: str


DEFAULTS = "{name}_defaults.h"   # the robot's model-based values (pyadapt gains, modelgen.gains)

_GATE = (
    Field("y_min", "N", "rad or m", "", "0 = off; fault campaign: the reference span - 1", "plausible measurement range "
          "[y_min, y_max] (y_min == y_max: none)"),
    Field("y_max", "N", "rad or m", "", "0 = off; fault campaign: the reference span + 1", "upper end of the range"),
    Field("y_jump", "N", "rad or m", "", "0 = off; pyadapt gains: 0.5", "largest accepted |y - predicted position| "
          "(<= 0: no check)"),
    Field("y_stuck", "N", "rad or m", "", "0 = off; pyadapt gains: y_jump / 10", "stuck: y unchanged while q_d "
          "moved more than this and is not coming towards y from further away (<= 0: no check)"),
)
_MODEL = (
    Field("torque_limit", "N", "Nm or N", "", "the spec's [limits] torque",
          "actuator saturation, <= 0: none"),
)
_REINIT = Field("reinit_after", "long", "samples", "", "500; 2.5 s / Ts in the fault campaign",
                ">= 1: rejections in a row (or failed steps) before re-init")
_INTEGRATOR = Field("integrator", "int", "-", "", "PA_INTEGRATOR_RK4 (0, the paper's laws)",
                    "PA_INTEGRATOR_RK4: one RK4 step per sample; PA_INTEGRATOR_DISCRETE: the "
                    "discrete-time form, one model evaluation per sample")
_HOLD = Field("saturation_hold", "long", "samples", "",
              "0 (the paper's laws); {name}_defaults.h, pyadapt gains and the fault campaign: "
              "4 loop time constants, 4 kv / (2 kp) of the slowest joint",
              ">= 0: the adaptation stays frozen this many samples after a clipped torque; "
              "> 0 also counts Lee-Khalil's T^s saturation as clipped")

SCHEMAS = {
    "lk": (
        Field("gamma", "P", "theta^2 s/rad^2", ">= 0", f"paper: 1 (planar2), 0.3 (Carleton); {DEFAULTS}",
              "adaptation gain Gamma = diag(gamma), Eq. (10)"),
        Field("kp", "N", "1/s^2", ">= 0", "paper: 4 (planar2), 36 (Carleton)", "Kp of Eq. (9)"),
        Field("kv", "N", "1/s", ">= 0", "paper: 4 (planar2), 12 (Carleton)",
              "Kv of Eq. (9) (the paper's Kd)"),
        Field("L1", "N", "-", "> 0", "1", "observer L1 = diag(L1), Eq. (11)"),
        Field("L2", "N", "-", "> 0", "1", "observer L2, Eq. (12)"),
        Field("saturation", "N", "Nm or N", "> 0", f"150 (planar2; unstated in the paper); {DEFAULTS}",
              "T^s level of Eq. (12)"),
        *_MODEL,
        Field("lower", "P", "theta", "", "the spec's bounds", "projection bounds a_i < b_i, "
              "Eq. (10)"),
        Field("upper", "P", "theta", "", "the spec's bounds", "b_i"),
        Field("theta0", "P", "theta", "", "the spec's initial values",
              "initial estimate, inside [a_i, b_i]"),
        *_GATE,
        Field("lambda0", "", "-", "> 0", "0.5", "lambda = lambda0 / (1 + |e|)"),
        Field("epsilon", "", "s", "> 0", f"1e-3 (planar2, Sec. 3.1), 0.01 (Carleton); >= Ts; {DEFAULTS}",
              "high-gain observer parameter eps"),
        Field("delta", "", "theta", "> 0", "0.05", "projection margin delta"),
        Field("Ts", "", "s", "> 0", "0.001 (planar2), 0.002 (Carleton)", "sample time"),
        _REINIT,
        _INTEGRATOR,
        _HOLD,
    ),
    "craig": (
        Field("gamma", "P", "theta^2 s/rad^2", ">= 0", f"paper: 1 (planar2), 0.1 (Carleton); {DEFAULTS}",
              "adaptation gain, Eq. (15)"),
        Field("kp", "N", "1/s^2", ">= 0", "paper: 4 (planar2), 36 (Carleton)", "Kp of Eq. (14)"),
        Field("kv", "N", "1/s", ">= 0", "paper: 4 (planar2), 12 (Carleton)", "Kv of Eq. (14)"),
        Field("psi", "N", "1/s", ">= 0", f"1; psi < kv (SPR); {DEFAULTS}", "Psi of E1 = E' + Psi E"),
        Field("K1", "N", "1/s", ">= 0", f"20 (planar2, Sec. 4.1); {DEFAULTS}",
              "observer gains, Eq. (17)"),
        Field("K2", "N", "1/s^2", ">= 0", f"300 (planar2, Sec. 4.1), 500 (Carleton); {DEFAULTS}",
              "observer gains, Eq. (17)"),
        *_MODEL,
        Field("lower", "P", "theta", "", "the spec's bounds", "reset bounds a_i < b_i, Eq. (16)"),
        Field("upper", "P", "theta", "", "the spec's bounds", "b_i"),
        Field("theta0", "P", "theta", "", "the spec's initial values",
              "initial estimate, inside [a_i, b_i]"),
        *_GATE,
        Field("delta", "", "theta", "> 0", "0.1", "reset margin delta"),
        Field("Ts", "", "s", "> 0", "0.001 (planar2), 0.002 (Carleton)", "sample time"),
        _REINIT,
        _INTEGRATOR,
        Field("position_measured", "int", "-", "", "0", "1: measured y instead of q_hat in M, "
              "C, G, Y"),
        _HOLD,
    ),
    "ekf": (
        Field("kp", "N", "1/s^2", ">= 0", "paper: 4 (planar2), 36 (Carleton)", "Kp of Eq. (14)"),
        Field("kv", "N", "1/s", ">= 0", "paper: 4 (planar2), 12 (Carleton)", "Kv of Eq. (14)"),
        Field("R", "N", "rad^2 s", "> 0", f"1e-4 (planar2, Sec. 5.1), 2e-4 (Carleton); {DEFAULTS}",
              "measurement-noise intensity (diagonal), Eqs. (25)-(26)"),
        Field("Q1", "N", "(Nm)^2 s", ">= 0", f"1e-2 (planar2), 0.8 (Carleton); {DEFAULTS}",
              "input-disturbance intensity (diagonal)"),
        Field("Q2", "P", "theta^2/s", ">= 0", "2.5e-3 (planar2), 1e-3 (Carleton)", "parameter-variation intensity (diagonal)"),
        Field("P0", "NX", "x^2", "> 0", f"1e-4 (q, qd), 1e-2 (theta) (planar2); {DEFAULTS}", "initial covariance (diagonal)"),
        *_MODEL,
        Field("lower", "P", "theta", "", "the spec's bounds",
              "parameter bounds: theta_hat is clipped to [lower, upper]"),
        Field("upper", "P", "theta", "", "the spec's bounds", "upper bounds"),
        Field("theta0", "P", "theta", "", "the spec's initial values",
              "initial estimate, inside [lower, upper]"),
        *_GATE,
        Field("gate_chi2", "", "-", "", "100 (fault campaign); 0: off",
              "innovation gate nu^T S^-1 nu <= gate_chi2 (<= 0: off)"),
        Field("pd_check_every", "long", "samples", "", "0 (every sample); 10 for big robots",
              ">= 0: P's full Cholesky check every this many samples (<= 1: every sample); "
              "between them only P finite with a positive diagonal"),
        Field("Ts", "", "s", "> 0", "0.001 (planar2), 0.002 (Carleton)", "sample time"),
        _REINIT,
        _INTEGRATOR,
    ),
}


def positive() -> set:
    """Field names every controller that has them requires > 0."""
    return {f.name for fs in SCHEMAS.values() for f in fs if f.valid == "> 0"}


def integer_fields() -> set:
    """Field names of C type int or long (every other field is real)."""
    return {f.name for fs in SCHEMAS.values() for f in fs if f.size in ("int", "long")}


def non_negative() -> set:
    return {f.name for fs in SCHEMAS.values() for f in fs if f.valid == ">= 0"}
