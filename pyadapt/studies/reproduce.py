"""`pyadapt reproduce`: the paper's simulation study (Secs. 3.1, 4.1, 5.1) from one command.

Every simulation case of the paper on `planar2` (square wave through Eq. (4), Kp = Kv = 4I,
Ts = 1 ms, theta_hat(0) = [1.5, 3]): Lee-Khalil Gamma = I and 50I, Craig Gamma = I, the EKF; each
without noise and with 12-bit resolver noise; each in continuous and sampled mode. Context runs
(computed torque with the true model, the adaptive laws with the true velocity, Craig with a
large Gamma) and a sensitivity study over the values the paper does not state complete it.
Writes report.md, results.json and figures.
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pyadapt.studies.experiment import Experiment, c_supported, run_experiment
from pyadapt.studies.runner import run_parallel

# Paper numbers: peak tracking error per link (rad); None where the simulation diverged.
PAPER = {
    ("lee-khalil", 1.0, "none"): [0.2662, 0.1114],
    ("lee-khalil", 1.0, "uniform"): [0.2973, 0.1352],
    ("lee-khalil", 50.0, "none"): [0.0173, 0.0274],
    ("lee-khalil", 50.0, "uniform"): None,  # "the simulation diverged"
    ("craig", 1.0, "none"): [0.2115, 0.1676],
    ("craig", 1.0, "uniform"): [0.2040, 0.1744],
    ("ekf", None, "none"): [0.4135, 0.1372],
    ("ekf", None, "uniform"): [0.4208, 0.1436],
}
MODES = ("continuous", "sampled")
FULL_DURATION = 60.0     # three square-wave periods
QUICK_DURATION = 15.0    # covers the first falling edge (t = 10 s), where the peaks occur
SENSITIVITY_DURATION = 25.0


@dataclass
class Case:
    id: str
    controller: str
    gamma: float | None
    noise: str
    mode: str
    params: dict = field(default_factory=dict)
    group: str = "paper"          # paper | context | sensitivity
    note: str = ""
    duration: float = FULL_DURATION
    noise_bits: int = 12

    @property
    def paper_peak(self):
        return PAPER.get((self.controller, self.gamma, self.noise)) if self.group == "paper" else None

    @property
    def paper_diverged(self):
        return (self.group == "paper" and (self.controller, self.gamma, self.noise) in PAPER
                and PAPER[(self.controller, self.gamma, self.noise)] is None)

    def twin_key(self):
        """Cases that differ only in their noise share this key."""
        return (self.controller, self.gamma, self.mode, json.dumps(self.params, sort_keys=True),
                self.duration)

    def clean_twin(self) -> "Case":
        return dataclasses.replace(self, id=f"{self.id}@clean", noise="none", group="twin",
                                   note=f"noise-free twin of {self.id}")

    def experiment(self) -> Experiment:
        params = dict(self.params)
        if self.gamma is not None and self.controller in ("lee-khalil", "craig"):
            params.setdefault("gamma", self.gamma)
        return Experiment(robot="planar2", controller=self.controller, mode=self.mode,
                          duration=self.duration, Ts=1e-3, seed=1,
                          trajectory={"kind": "square", "amplitude": 1.0, "period": 20.0},
                          noise={"kind": self.noise, "bits": self.noise_bits}, params=params,
                          source=f"reproduce:{self.id}")


def paper_cases(modes=MODES, duration=FULL_DURATION):
    cases = []
    for mode in modes:
        for noise in ("none", "uniform"):
            tag = "noise" if noise != "none" else "clean"
            for ctrl, gamma in (("lee-khalil", 1.0), ("lee-khalil", 50.0), ("craig", 1.0),
                                ("ekf", None)):
                g = "" if gamma is None else f"-g{gamma:g}"
                cases.append(Case(f"{ctrl}{g}-{tag}-{mode}", ctrl, gamma, noise, mode,
                                  duration=duration))
    return cases


def context_cases(duration=FULL_DURATION):
    return [
        Case("computed-torque-true-model", "computed-torque", None, "none", "sampled",
             group="context", duration=duration, note="true parameters and true state"),
        Case("lee-khalil-g1-full-state", "lee-khalil", 1.0, "none", "sampled",
             {"full_state": True}, "context", "true e, de/dt (no observer)", duration),
        Case("craig-g1-full-state", "craig", 1.0, "none", "sampled", {"full_state": True},
             "context", "true q, qdot, qdd (no observer)", duration),
        Case("craig-g10-clean-continuous", "craig", 10.0, "none", "continuous", group="context",
             note="paper: Gamma much larger than I diverges", duration=duration),
        Case("craig-g30-clean-continuous", "craig", 30.0, "none", "continuous", group="context",
             note="paper: Gamma much larger than I diverges", duration=duration),
    ]


def sensitivity_cases(duration=SENSITIVITY_DURATION):
    """Each unstated value varied around its default, one at a time (continuous mode)."""
    c = []

    def add(key, value, ctrl, gamma, noise, params, bits=12):
        g = "" if gamma is None else f"-g{gamma:g}"
        c.append(Case(f"sens-{key}={value}-{ctrl}{g}-{noise}", ctrl, gamma, noise, "continuous",
                      params, "sensitivity", f"{key} = {value}", duration, bits))

    for lam in (0.25, 0.5, 1.0, 2.0):
        add("lambda0", lam, "lee-khalil", 1.0, "none", {"lambda0": lam})
        add("lambda0", lam, "lee-khalil", 50.0, "none", {"lambda0": lam})
    for sat in (100.0, 150.0, 300.0):
        add("saturation", sat, "lee-khalil", 1.0, "none", {"saturation": sat})
    for delta in (0.01, 0.05):
        add("delta", delta, "lee-khalil", 50.0, "uniform", {"delta": delta})
    for bits in (10, 12, 14):
        add("bits", bits, "lee-khalil", 50.0, "uniform", {}, bits)
    for bits in (9, 10, 11):
        add("bits", bits, "lee-khalil", 1.0, "uniform", {}, bits)
    for ctrl, gamma in (("lee-khalil", 1.0), ("craig", 1.0), ("ekf", None)):
        add("noise_form", "quantize", ctrl, gamma, "quantize", {})
    for pos in ("observer", "measured"):
        add("craig_position", pos, "craig", 1.0, "none", {"position": pos})
        add("craig_position", pos, "craig", 1.0, "uniform", {"position": pos})
    for R in (1e-5, 1e-4, 1.5e-4, 2e-4, 1e-3):
        add("ekf_R_intensity", R, "ekf", None, "none", {"R": R})
    for R in (1.5e-4, 2e-4):
        add("ekf_R_intensity", R, "ekf", None, "uniform", {"R": R})
    add("ekf_R_kind", "variance", "ekf", None, "none", {"R_kind": "variance"})
    add("ekf_R_kind", "variance", "ekf", None, "uniform", {"R_kind": "variance"})
    return c


def with_twins(cases):
    """Add a noise-free twin for every noisy case that has none (torque noise is measured as
    the torque difference to it)."""
    clean = {c.twin_key() for c in cases if c.noise == "none"}
    twins = []
    for c in cases:
        if c.noise != "none" and c.twin_key() not in clean:
            twins.append(c.clean_twin())
            clean.add(c.twin_key())
    return cases + twins


def torque_noise(runs):
    """RMS over the run of T(noisy) - T(noise-free twin), per joint (0 for noise-free cases)."""
    clean = {c.twin_key(): r for c, r, _, _ in runs if c.noise == "none"}
    out = {}
    for c, r, _, _ in runs:
        if c.noise == "none":
            out[c.id] = [0.0] * r.torque.shape[1]
            continue
        ref = clean[c.twin_key()]
        k = min(len(r.t), len(ref.t))
        d = r.torque[:k] - ref.torque[:k]
        out[c.id] = np.sqrt(np.mean(d ** 2, axis=0)).tolist() if k else None
    return out


def _run_case(args):
    case, backend = args
    t0 = time.perf_counter()
    # the C core implements the sampled mode of the output-feedback controllers; continuous
    # cases and the baselines always run in Python
    exp = case.experiment()
    use = backend if case.mode == "sampled" and c_supported(exp) else "python"
    result, metrics = run_experiment(exp, backend=use)
    return case, result, metrics, time.perf_counter() - t0


def case_record(case: Case, metrics: dict, seconds: float, noise_rms) -> dict:
    return {
        "id": case.id, "group": case.group, "controller": case.controller, "gamma": case.gamma,
        "noise": case.noise if case.noise == "none" else f"{case.noise}-{case.noise_bits}bit",
        "mode": case.mode, "params": case.params, "note": case.note,
        "peak_error": metrics["peak_error"], "paper_peak_error": case.paper_peak,
        "paper_diverged": case.paper_diverged, "diverged": metrics["diverged"],
        "diverged_at": metrics["diverged_at"], "final_theta": metrics["final_theta"],
        "torque_noise_rms": noise_rms,
        "torque_ripple_rms": metrics["torque_ripple_rms"],
        "theta_2pct_time": metrics["theta_2pct_time"],
        "peak_error_time": metrics["peak_error_time"],
        "observer_peak_error": metrics["observer_peak_error"],
        "duration": metrics["duration"], "wall_seconds": round(seconds, 2),
    }


def _fmt(v, digits=4):
    if v is None:
        return "—"
    if isinstance(v, list):
        return ", ".join(_fmt(x, digits) for x in v)
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def _deviation(ours, paper):
    if ours is None or paper is None:
        return "—"
    return ", ".join(f"{100 * (o - p) / p:+.1f}%" for o, p in zip(ours, paper))


def write_report(out: Path, records: list, defaults_text: str, quick: bool, total_s: float,
                 backend: str = "python"):
    by_id = {r["id"]: r for r in records}
    L = ["# Reproduction of the paper's simulation study (planar2)", ""]
    L += [f"{'Quick run (sampled mode, ' + str(QUICK_DURATION) + ' s)' if quick else 'Full run'}; "
          f"backend {backend} (sampled-mode cases; continuous mode runs in Python); "
          f"wall time {total_s:.0f} s. Rerun: `pyadapt reproduce{' --quick' if quick else ''}"
          f"{' --backend c' if backend == 'c' else ''}`.", ""]
    L += ["## Settings (paper values and our choices for unstated ones)", "", defaults_text, ""]
    L += ["## Peak tracking error: paper vs ours", "",
          "| case | mode | paper peak (rad) | ours (rad) | deviation | diverged (paper/ours) | "
          "torque noise RMS (Nm) | theta 2% time (s) |",
          "|---|---|---|---|---|---|---|---|"]
    for r in records:
        if r["group"] != "paper":
            continue
        div = f"{'yes' if r['paper_diverged'] else 'no'} / " + (
            f"yes (t = {r['diverged_at']:.2f} s)" if r["diverged"] else "no")
        L.append(f"| {r['id'].rsplit('-', 1)[0]} | {r['mode']} | {_fmt(r['paper_peak_error'])} | "
                 f"{_fmt(r['peak_error'])} | {_deviation(r['peak_error'], r['paper_peak_error'])} | "
                 f"{div} | {_fmt(r['torque_noise_rms'], 3)} | {_fmt(r['theta_2pct_time'], 1)} |")
    L.append("")
    L += claims_section(by_id)
    ctx = [r for r in records if r["group"] == "context"]
    if ctx:
        L += ["## Context runs", "", "| case | note | peak (rad) | diverged | final theta |",
              "|---|---|---|---|---|"]
        for r in ctx:
            L.append(f"| {r['id']} | {r['note']} | {_fmt(r['peak_error'])} | "
                     f"{'yes' if r['diverged'] else 'no'} | {_fmt(r['final_theta'], 3)} |")
        L.append("")
    sens = [r for r in records if r["group"] == "sensitivity"]
    if sens:
        L += ["## Sensitivity to the unstated values", "",
              f"One value varied at a time, continuous mode, {SENSITIVITY_DURATION:g} s "
              "(the peaks occur at the first falling edge, t = 10-12 s). Paper peak shown for the "
              "matching case.", "",
              "| varied | case | paper peak | ours | deviation | diverged | torque noise RMS |",
              "|---|---|---|---|---|---|---|"]
        for r in sens:
            paper = PAPER.get((r["controller"], r["gamma"], "uniform" if r["noise"] != "none"
                               else "none"))
            L.append(f"| {r['note']} | {r['controller']} Γ={_fmt(r['gamma'], 0)} {r['noise']} | "
                     f"{_fmt(paper)} | {_fmt(r['peak_error'])} | {_deviation(r['peak_error'], paper)} "
                     f"| {'yes' if r['diverged'] else 'no'} | {_fmt(r['torque_noise_rms'], 3)} |")
        L.append("")
    L += bracket_section(records)
    L += ["## Figures", "", "Per case: `figures/<case>/{tracking,tracking_error,parameters,torque,"
          "observer_error}.png`; overlays: `figures/overlay_link1.png`, `figures/overlay_link2.png`,"
          " `figures/torque_noise.png`.", ""]
    (out / "report.md").write_text("\n".join(L) + "\n")


def bracket_section(records, tolerance=0.15):
    """For every paper number our default misses by more than 15%, the runs (other mode or an
    unstated value varied) whose results bracket it."""
    L = ["## Paper numbers outside 15% at the defaults, and the assumptions that bracket them",
         ""]
    found = False
    for r in records:
        paper = r["paper_peak_error"]
        if r["group"] != "paper" or paper is None or r["diverged"]:
            continue
        for j, (ours, ref) in enumerate(zip(r["peak_error"], paper)):
            if abs(ours - ref) <= tolerance * ref:
                continue
            found = True
            peers = [x for x in records
                     if x["controller"] == r["controller"] and x["gamma"] == r["gamma"]
                     and (x["noise"] == "none") == (r["noise"] == "none") and not x["diverged"]]
            label = lambda x: (x["note"] or "defaults") + f", {x['mode']}"  # noqa: E731
            below = [x for x in peers if x["peak_error"][j] <= ref]
            above = [x for x in peers if x["peak_error"][j] >= ref]
            head = (f"- {r['id']}, link {j + 1}: paper {ref:.4f}, ours {ours:.4f} "
                    f"({100 * (ours - ref) / ref:+.1f}%)")
            if below and above:
                lo = max(below, key=lambda x: x["peak_error"][j])
                hi = min(above, key=lambda x: x["peak_error"][j])
                L.append(f"{head}: bracketed by {label(lo)} → {lo['peak_error'][j]:.4f} and "
                         f"{label(hi)} → {hi['peak_error'][j]:.4f}.")
            else:
                L.append(f"{head}: **not bracketed** by the runs here.")
    if not found:
        L.append("None.")
    L.append("")
    return L


def claims_section(by_id):
    """The paper's qualitative claims, each stated with our numbers."""
    L = ["## The paper's qualitative claims, with our numbers", ""]
    for mode in MODES:
        g1 = by_id.get(f"lee-khalil-g1-clean-{mode}")
        g50 = by_id.get(f"lee-khalil-g50-clean-{mode}")
        lkn = by_id.get(f"lee-khalil-g1-noise-{mode}")
        crn = by_id.get(f"craig-g1-noise-{mode}")
        ekn = by_id.get(f"ekf-noise-{mode}")
        ek = by_id.get(f"ekf-clean-{mode}")
        cr = by_id.get(f"craig-g1-clean-{mode}")
        g50n = by_id.get(f"lee-khalil-g50-noise-{mode}")
        if not all((g1, g50, lkn, crn, ekn, ek, cr, g50n)):
            continue
        L.append(f"### {mode} mode")
        L.append("")

        def holds(ok):
            return "**holds**" if ok else "**does not hold**"

        ok = not g50["diverged"] and max(g50["peak_error"]) < 0.5 * max(g1["peak_error"])
        L.append(f"- Lee–Khalil Γ = 50I has a far lower peak than Γ = I without noise: {holds(ok)} "
                 f"— Γ = 50I {_fmt(g50['peak_error'])} rad"
                 f"{' (diverged at t = %.2f s)' % g50['diverged_at'] if g50['diverged'] else ''}"
                 f" vs Γ = I {_fmt(g1['peak_error'])} rad.")
        lk_t, cr_t, ek_t = (np.mean(r["torque_noise_rms"]) for r in (lkn, crn, ekn))
        ok = lk_t > 3 * cr_t and ek_t < cr_t
        L.append(f"- With noise, Lee–Khalil's torque is far noisier than Craig's and the EKF's is "
                 f"cleanest: {holds(ok)} — torque noise RMS (mean over links): Lee–Khalil "
                 f"{lk_t:.3g} Nm, Craig {cr_t:.3g} Nm, EKF {ek_t:.3g} Nm.")
        peaks1 = {"Lee–Khalil": g1["peak_error"][0], "Craig": cr["peak_error"][0],
                  "EKF": ek["peak_error"][0]}
        ok = max(peaks1, key=peaks1.get) == "EKF"
        L.append(f"- The EKF has the largest early peak on link 1: {holds(ok)} — link-1 peaks "
                 + ", ".join(f"{k} {v:.4f}" for k, v in peaks1.items()) + " rad.")
        conv = {"Lee–Khalil Γ=I": g1["theta_2pct_time"], "Craig Γ=I": cr["theta_2pct_time"],
                "EKF": ek["theta_2pct_time"]}
        finite = {k: v for k, v in conv.items() if v is not None}
        ok = bool(finite) and min(finite, key=finite.get) == "EKF"
        L.append(f"- The EKF has the fastest parameter convergence: {holds(ok)} — time until every "
                 "estimate stays within 2% of its true value: "
                 + ", ".join(f"{k} {_fmt(v, 1)} s" for k, v in conv.items())
                 + " (— = not within 2% by the end of the run).")
        thn = g50n["final_theta"]
        L.append("- Lee–Khalil Γ = 50I with noise degrades: "
                 + (f"it **diverges** at t = {g50n['diverged_at']:.2f} s." if g50n["diverged"]
                    else f"it does **not** diverge in {g50n['duration']:.0f} s; peak "
                    f"{_fmt(g50n['peak_error'])} rad, final θ̂ = {_fmt(thn, 3)} (true [1, 2]), "
                    f"torque noise RMS {_fmt(g50n['torque_noise_rms'], 3)} Nm."))
        L.append("")
    big = [by_id[k] for k in ("craig-g10-clean-continuous", "craig-g30-clean-continuous")
           if k in by_id]
    cr = by_id.get("craig-g1-clean-continuous")
    if big and cr:
        L.append("- Craig with Γ much larger than I degrades or diverges: "
                 + "; ".join(f"Γ = {r['gamma']:g}: peak {_fmt(r['peak_error'])} rad"
                             + (f", diverged at t = {r['diverged_at']:.2f} s" if r["diverged"] else "")
                             for r in big)
                 + f" (Γ = 1: {_fmt(cr['peak_error'])} rad).")
        L.append("")
    return L


def defaults_text():
    from pyadapt.controllers.craig import CraigConfig
    from pyadapt.controllers.ekf import EKFConfig
    from pyadapt.controllers.lee_khalil import LeeKhalilConfig

    lk, cr, ek = LeeKhalilConfig(), CraigConfig(), EKFConfig()
    return "\n".join([
        "- Plant: planar2, θ = [1, 2], θ̂(0) = [1.5, 3], bounds [0.1, 10]; starts at rest at 0; "
        "RK4 with h = Ts = 1 ms.",
        "- Reference: ±1 rad square wave, period 20 s, +1 for the first half period, same command "
        "on both joints, through G(s) = 4/(s²+4s+4) (exact closed form).",
        "- Noise: uniform in ±½ LSB of a 12-bit resolver (LSB = 2π/4096 rad), independent per "
        "joint and sample, seed 1; continuous mode holds each sample's noise over the step.",
        f"- Lee–Khalil: Kp = Kv = 4I, ε = {lk.epsilon:g}, L1 = L2 = I, **λ0 = {lk.lambda0:g}** "
        f"(unstated), **T^s saturation ±{lk.saturation:g} Nm** (unstated), **projection δ = "
        f"{lk.delta:g}** (unstated), bounds from the spec.",
        f"- Craig: Kp = Kv = 4I, Ψ = I, K1 = {cr.K1:g}, K2 = {cr.K2:g}; **Ĉ(q̂, q̂̇) q̂̇ with the "
        f"observer's q̂ in M̂, Ĉ, Ĝ and Y** (unstated), q̂̈ = q̈* + K2 (y − q̂); **reset δ = "
        f"{cr.delta:g}** (unstated).",
        f"- EKF: R = {ek.R:g} I, Q1 = {ek.Q1:g} I, Q2 = {ek.Q2:g} I, P0 = diag(1e-4 ×4, 1e-2 ×2); "
        "**R enters Eqs. (25)-(26) as a continuous-time intensity** (unstated).",
        "- Modes: *continuous* integrates plant, observer, adaptation and Riccati equation in one "
        "RK4 (the paper's description); *sampled* holds y_k and T_k over Ts and advances the "
        "controller by one RK4 step (the C core's semantics).",
        f"- Runs last {FULL_DURATION:g} s (three periods; the paper's run length is unstated). "
        "Torque noise RMS = RMS over the run of the difference between the torque with "
        "measurement noise and the torque of the same case without noise (0 for noise-free "
        "cases).",
    ])


def reproduce(out, quick=False, workers=None, progress=True, backend="python") -> dict:
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    if quick:
        cases = paper_cases(modes=("sampled",), duration=QUICK_DURATION)
    else:
        cases = paper_cases() + context_cases() + sensitivity_cases()
    t0 = time.perf_counter()
    if backend == "c":  # build the C extensions once, before the workers need them
        from pyadapt.native.bindings import load_model_lib
        load_model_lib("planar2")
    runs = run_parallel(_run_case, [(c, backend) for c in with_twins(cases)], workers, progress,
                        "reproduce")
    total = time.perf_counter() - t0
    noise_rms = torque_noise(runs)
    records = [case_record(c, m, s, noise_rms[c.id]) for c, _, m, s in runs if c.group != "twin"]
    results = {"cases": records, "quick": quick, "backend": backend, "runs": len(runs),
               "wall_seconds": round(total, 1)}
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    write_figures(out / "figures", runs, noise_rms)
    write_report(out, records, defaults_text(), quick, total, backend)
    return results


def write_figures(figdir: Path, runs, noise_rms):
    from pyadapt.model import load_robot
    from pyadapt.studies.plots import bar_chart, overlay_errors, run_figures

    model = load_robot("planar2")
    for case, result, _, _ in runs:
        if case.group == "paper":
            run_figures(result, model, figdir / case.id, title=f"({case.id})")
    mode = "continuous" if any(c.mode == "continuous" for c, *_ in runs) else "sampled"
    wanted = {f"lee-khalil-g1-clean-{mode}": "Lee–Khalil Γ=I", f"craig-g1-clean-{mode}": "Craig Γ=I",
              f"ekf-clean-{mode}": "EKF"}
    series = {wanted[c.id]: (r.t, r.error) for c, r, _, _ in runs if c.id in wanted}
    for j in range(model.n):
        overlay_errors(series, j, figdir / f"overlay_link{j + 1}.png",
                       f"Link {j + 1} tracking error, no noise ({mode})")
    noisy = [c.id for c, *_ in runs if c.group == "paper" and c.noise != "none"]
    bar_chart(noisy, [np.mean(noise_rms[i]) for i in noisy],
              figdir / "torque_noise.png", "Nm", "Torque noise RMS with 12-bit noise")
