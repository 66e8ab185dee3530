"""Figures like the paper's: tracking error, parameter estimation error, torques, observer error."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

STYLES = ["-", "--", ":", "-."]


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _per_joint(ax, t, data, label, names):
    for i in range(data.shape[1]):
        ax.plot(t, data[:, i], STYLES[i % 4], lw=0.9, label=f"{label} {names[i]}")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)


def run_figures(result, model, outdir, title="") -> list[Path]:
    """Write the four figures of one run into `outdir`; returns their paths."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    t = result.t
    joints = model.joints
    files = []

    fig, ax = plt.subplots(figsize=(7, 3.2))
    _per_joint(ax, t, result.error, "e", joints)
    ax.set(xlabel="time (s)", ylabel="q - q_d (rad)", title=f"Tracking error {title}")
    files.append(_save(fig, out / "tracking_error.png"))

    fig, ax = plt.subplots(figsize=(7, 3.2))
    err = result.theta_hat - model.theta_true
    if model.p <= 8:
        _per_joint(ax, t, err, "error", model.parameter_names)
        ax.set(ylabel="theta_hat - theta")
    else:   # dozens of base parameters: each one's error scaled by |theta|, and the total
        scale = np.maximum(np.abs(model.theta_true), 1e-2 * np.abs(model.theta_true).max())
        ax.plot(t, err / scale, lw=0.5, color="0.6")
        ax.plot(t, np.linalg.norm(err, axis=1) / np.linalg.norm(model.theta_true), "k", lw=1.5,
                label="|theta_hat - theta| / |theta|")
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        ax.set(ylabel=f"relative error ({model.p} parameters, grey)")
    ax.set(xlabel="time (s)", title=f"Parameter estimation error {title}")
    files.append(_save(fig, out / "parameters.png"))

    fig, ax = plt.subplots(figsize=(7, 3.2))
    _per_joint(ax, t, result.torque, "T", joints)
    ax.set(xlabel="time (s)", ylabel="torque (Nm)", title=f"Computed torque {title}")
    files.append(_save(fig, out / "torque.png"))

    est = result.estimates
    if "q_hat" in est:
        obs = est["q_hat"] - result.q
    elif "e_hat" in est:
        obs = est["e_hat"] - result.error
    else:
        obs = None
    if obs is not None:
        fig, ax = plt.subplots(figsize=(7, 3.2))
        _per_joint(ax, t, obs, "position estimate error", joints)
        ax.set(xlabel="time (s)", ylabel="rad", title=f"Observer error {title}")
        files.append(_save(fig, out / "observer_error.png"))
    return files


def overlay_errors(series: dict, joint: int, path, title):
    """Tracking error of one joint for several runs on one axis ({label: (t, e)})."""
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for k, (label, (t, e)) in enumerate(series.items()):
        ax.plot(t, e[:, joint], STYLES[k % 4], lw=0.9, label=label)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    ax.set(xlabel="time (s)", ylabel="rad", title=title)
    return _save(fig, path)


def bar_chart(labels, values, path, ylabel, title):
    fig, ax = plt.subplots(figsize=(7, 3.2))
    x = np.arange(len(labels))
    ax.bar(x, values)
    ax.set_xticks(x, labels, rotation=30, ha="right", fontsize=8)
    ax.set(ylabel=ylabel, title=title)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


def run_figures_lab(res, outdir, title=""):
    """Position error, parameter estimates and torques of one lab-twin run."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    t = res["t"]
    names = ["link 1", "link 2"]
    fig, ax = plt.subplots(figsize=(7, 3.2))
    _per_joint(ax, t, res["q_m"] - res["q_des"], "e", names)
    ax.set(xlabel="time (s)", ylabel="rad", title=f"Position error {title}")
    _save(fig, out / "position_error.png")
    fig, ax = plt.subplots(figsize=(7, 3.2))
    _per_joint(ax, t, res["theta_hat"], "estimate", ["θ1", "θ2", "θ3"])
    ax.set(xlabel="time (s)", ylabel="", title=f"Parameter estimates {title}")
    _save(fig, out / "parameters.png")
    fig, ax = plt.subplots(figsize=(7, 3.2))
    _per_joint(ax, t, res["tau_cmd"], "T", names)
    ax.set(xlabel="time (s)", ylabel="Nm", title=f"Computed torque {title}")
    _save(fig, out / "torque.png")
