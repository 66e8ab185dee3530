"""Run metrics: peak error, parameter convergence, torque noise, observer error."""
from __future__ import annotations

import numpy as np

from modelgen.physical import pseudo_inertia

from pyadapt.status import status_counts

TORQUE_HF_CUTOFF_HZ = 10.0   # torque content above this counts as noise (closed loop ~0.3 Hz)
RIPPLE_WINDOW = 21           # samples of the running median in torque_ripple_rms


def highpass_rms(signal, dt, cutoff_hz=TORQUE_HF_CUTOFF_HZ):
    """Per-column RMS of the part of `signal` above `cutoff_hz` (FFT brick-wall high-pass)."""
    x = np.asarray(signal, float)
    if x.shape[0] < 4:
        return np.zeros(x.shape[1])
    x = x - x.mean(axis=0)
    spec = np.fft.rfft(x, axis=0)
    freqs = np.fft.rfftfreq(x.shape[0], dt)
    spec[freqs < cutoff_hz] = 0.0
    hf = np.fft.irfft(spec, n=x.shape[0], axis=0)
    return np.sqrt(np.mean(hf ** 2, axis=0))


def median_residual_rms(signal, window=RIPPLE_WINDOW):
    """Per-column RMS of signal minus its centred running median over `window` samples.

    This is the sample-to-sample noise of a torque signal: a running median follows the
    reference's acceleration steps (which a linear high-pass would count as noise) but not
    the measurement-noise-driven fluctuation."""
    x = np.asarray(signal, float)
    if x.shape[0] < window:
        return np.zeros(x.shape[1])
    half = window // 2
    padded = np.pad(x, ((half, half), (0, 0)), mode="edge")
    med = np.median(np.lib.stride_tricks.sliding_window_view(padded, window, axis=0), axis=-1)
    return np.sqrt(np.mean((x - med) ** 2, axis=0))


def convergence_time(t, theta_hat, theta_true, tol=0.02):
    """First time after which every |theta_hat_i - theta_i| <= tol |theta_i| holds to the end
    (None if it never settles)."""
    rel = np.abs(theta_hat - theta_true) / np.maximum(np.abs(theta_true), 1e-12)
    bad = np.nonzero((rel > tol).any(axis=1))[0]
    if bad.size == 0:
        return float(t[0]) if t.size else None
    if bad[-1] + 1 >= t.size:
        return None
    return float(t[bad[-1] + 1])


def observer_error(result):
    """Peak |estimate - truth| of position (and velocity) estimates, per joint."""
    est = result.estimates
    out = {}
    if "q_hat" in est:
        out["position"] = np.abs(est["q_hat"] - result.q).max(axis=0)
        out["velocity"] = np.abs(est["qd_hat"] - result.qd).max(axis=0)
    elif "e_hat" in est:
        out["position"] = np.abs(est["e_hat"] - result.error).max(axis=0)
        out["velocity"] = np.abs(est["edot_hat"] - (result.qd - result.qd_des)).max(axis=0)
    return out


def estimated_positions(result):
    """The controller's position estimate at every logged sample (the true q for baselines)."""
    est = result.estimates
    if "q_hat" in est:
        return est["q_hat"]
    if "e_hat" in est:
        return result.q_des + est["e_hat"]
    return result.q


def mass_eigs(result, model) -> np.ndarray:
    """Per logged sample, the smallest eigenvalue of the estimated mass matrix
    M(q_hat, theta_hat) (<= 0: the estimate was not a physical robot there)."""
    q_hat, th = estimated_positions(result), result.theta_hat
    if not len(q_hat):
        return np.zeros(0)
    M = np.array([model.mass_matrix(q, t) for q, t in zip(q_hat, th)])
    return np.linalg.eigvalsh(M)[:, 0]


def inconsistent_samples(theta_hat, lay) -> int:
    """parameters = "physical": logged samples at which some body's pseudo-inertia is not
    positive definite or an extra is negative (modelgen.physical, all samples at once)."""
    th = np.asarray(theta_hat, float)
    bad = np.zeros(len(th), dtype=bool)
    for at in lay.at:
        bad |= ~(np.linalg.eigvalsh(pseudo_inertia(th[:, at:at + 10]))[:, 0] > 0)
    for k in lay.nonneg:
        bad |= ~(th[:, k] >= 0)
    return int(bad.sum())


def mass_and_consistency(result, model) -> dict:
    """The estimate-validity fields of metrics.json: min_mass_eig, mass_not_pd_samples and
    physically_inconsistent_samples (None unless the parameter set is physical)."""
    eig = mass_eigs(result, model)
    return {"min_mass_eig": float(eig.min()) if eig.size else None,
            "mass_not_pd_samples": int(np.sum(~(eig > 0))),
            "physically_inconsistent_samples": (None if model.physical is None else
                                                inconsistent_samples(result.theta_hat,
                                                                     model.physical))}


def run_metrics(result, model, cutoff_hz=TORQUE_HF_CUTOFF_HZ) -> dict:
    e = np.abs(result.error)
    n = model.n
    theta_true = model.theta_true
    th = result.theta_hat
    return {
        "peak_error": e.max(axis=0).tolist() if e.size else [None] * n,
        "peak_error_time": result.t[e.argmax(axis=0)].tolist() if e.size else [None] * n,
        "rms_error": np.sqrt(np.mean(result.error ** 2, axis=0)).tolist() if e.size else [None] * n,
        "final_theta": th[-1].tolist() if th.size else None,
        # relative where the true value is non-zero, absolute otherwise (base parameters of
        # serial robots can be exactly 0)
        "final_theta_rel_error": np.where(theta_true != 0, (th[-1] - theta_true)
                                          / np.where(theta_true != 0, theta_true, 1.0),
                                          th[-1] - theta_true).tolist() if th.size else None,
        "theta_2pct_time": convergence_time(result.t, th, theta_true, 0.02),
        "torque_peak": np.abs(result.torque).max(axis=0).tolist() if e.size else [None] * n,
        "torque_ripple_rms": median_residual_rms(result.torque).tolist(),
        "torque_hf_rms": highpass_rms(result.torque, result.Ts, cutoff_hz).tolist(),
        "torque_hf_cutoff_hz": cutoff_hz,
        "observer_peak_error": {k: (None if v is None else v.tolist())
                                for k, v in observer_error(result).items()},
        **mass_and_consistency(result, model),
        "status_counts": status_counts(result.status),
        "outliers": int(result.outliers),
        "recoveries": int(result.recoveries),
        "diverged": bool(result.diverged),
        "diverged_at": result.diverged_at,
        "duration": float(result.t[-1] + result.Ts) if result.t.size else 0.0,
    }
