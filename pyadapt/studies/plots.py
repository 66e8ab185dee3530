"""Figures like the paper's: position and reference, tracking error, parameter estimation error,
torques, observer error; one panel per joint in the joint's units (rad/Nm, or m/N if prismatic)."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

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


def _joint_panels(model, t, series, ylabel, title, path):
    """One panel per joint (own y axis and unit: prismatic joints in m and N); `series` is a
    list of (label, style, (steps, n) array); `ylabel(unit_pos, unit_force)` names the axis."""
    n = model.n
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.15 + 1.25 * n), sharex=True, squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        for label, style, data in series:
            ax.plot(t, data[:, i], style, lw=0.9, label=label)
        ax.set_ylabel(f"{model.joints[i]}\n{ylabel(*model.units(i))}", fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        ax.ticklabel_format(axis="y", useOffset=False)
    if len(series) > 1:
        axes[0, 0].legend(loc="best", fontsize=7)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("time (s)")
    return _save(fig, path)


def _parameter_groups(model) -> list[tuple[str, list[int]]]:
    """Parameters grouped per joint by the name prefix the serial/URDF sets give them
    (`<joint>_<param>`); the rest (the spec's own names) in one group."""
    groups = {name: [] for name in model.joints}
    rest = []
    for k, pname in enumerate(model.parameter_names):
        owner = max((j for j in model.joints if pname.startswith(j + "_")), key=len, default=None)
        (groups[owner] if owner is not None else rest).append(k)
    out = [(j, ks) for j, ks in groups.items() if ks]
    return out + ([("other", rest)] if rest else [])


def _parameter_figure(result, model, title, path):
    t = result.t
    err = result.theta_hat - model.theta_true
    if model.p <= 8:
        fig, ax = plt.subplots(figsize=(7, 3.2))
        _per_joint(ax, t, err, "error", model.parameter_names)
        ax.set(xlabel="time (s)", ylabel="theta_hat - theta",
               title=f"Parameter estimation error {title}")
        return _save(fig, path)
    # dozens of parameters: one panel per link, each parameter's error relative to |theta|
    # (floored at 1 % of the largest), labelled by its name within the link
    scale = np.maximum(np.abs(model.theta_true), 1e-2 * np.abs(model.theta_true).max())
    groups = _parameter_groups(model)
    fig, axes = plt.subplots(len(groups), 1, figsize=(7, 1.15 + 1.35 * len(groups)),
                             sharex=True, squeeze=False)
    for ax, (owner, ks) in zip(axes[:, 0], groups):
        for m, k in enumerate(ks):
            label = model.parameter_names[k]
            label = label[len(owner) + 1:] if label.startswith(owner + "_") else label
            ax.plot(t, err[:, k] / scale[k], STYLES[(m // 10) % 4], lw=0.8, label=label)
        ax.set_ylabel(f"{owner}\nrel. error", fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=6, ncol=1 + len(ks) // 8)
    axes[0, 0].set_title(f"Parameter estimation error (theta_hat - theta) / |theta| {title}")
    axes[-1, 0].set_xlabel("time (s)")
    return _save(fig, path)


def run_figures(result, model, outdir, title="") -> list[Path]:
    """Write the figures of one run into `outdir` (one panel per joint, in the joint's units);
    returns their paths."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    t = result.t
    files = [
        _joint_panels(model, t, [("q", "-", result.q), ("q_d", "--", result.q_des)],
                      lambda pos, _f: f"({pos})", f"Position and reference {title}",
                      out / "tracking.png"),
        _joint_panels(model, t, [("e", "-", result.error)], lambda pos, _f: f"q - q_d ({pos})",
                      f"Tracking error {title}", out / "tracking_error.png"),
        _parameter_figure(result, model, title, out / "parameters.png"),
        _joint_panels(model, t, [("T", "-", result.torque)], lambda _p, force: f"({force})",
                      f"Computed torque / force {title}", out / "torque.png"),
    ]
    est = result.estimates
    if "q_hat" in est:
        obs = est["q_hat"] - result.q
    elif "e_hat" in est:
        obs = est["e_hat"] - result.error
    else:
        obs = None
    if obs is not None:
        files.append(_joint_panels(model, t, [("estimate error", "-", obs)],
                                   lambda pos, _f: f"({pos})",
                                   f"Observer position estimate error {title}",
                                   out / "observer_error.png"))
    return files


def overlay_errors(series: dict, joint: int, path, title, unit="rad"):
    """Tracking error of one joint for several runs on one axis ({label: (t, e)})."""
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for k, (label, (t, e)) in enumerate(series.items()):
        ax.plot(t, e[:, joint], STYLES[k % 4], lw=0.9, label=label)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    ax.set(xlabel="time (s)", ylabel=f"q - q_d ({unit})", title=title)
    return _save(fig, path)


def bar_chart(labels, values, path, ylabel, title):
    fig, ax = plt.subplots(figsize=(7, 3.2))
    x = np.arange(len(labels))
    ax.bar(x, values)
    positive = [v for v in values if v > 0]
    if positive and max(positive) > 10 * min(positive):   # values spanning decades: log axis
        ax.set_yscale("log")
    ax.set_xticks(x, labels, rotation=30, ha="right", fontsize=8)
    ax.set(ylabel=ylabel, title=title)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


def run_figures_lab(res, outdir, title=""):
    """Position error, parameter estimates and torques of one lab-twin run (the Carleton
    robot: two revolute links driven, three parameters)."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    t = res["t"]
    links = SimpleNamespace(n=2, joints=["link 1", "link 2"], units=lambda _j: ("rad", "Nm"))
    _joint_panels(links, t, [("e", "-", res["q_m"] - res["q_des"])],
                  lambda pos, _f: f"q - q_d ({pos})", f"Position error {title}",
                  out / "position_error.png")
    fig, ax = plt.subplots(figsize=(7, 3.2))
    _per_joint(ax, t, res["theta_hat"], "estimate", ["θ1", "θ2", "θ3"])
    ax.set(xlabel="time (s)", ylabel="", title=f"Parameter estimates {title}")
    _save(fig, out / "parameters.png")
    _joint_panels(links, t, [("T", "-", res["tau_cmd"])], lambda _p, force: f"({force})",
                  f"Computed torque {title}", out / "torque.png")
