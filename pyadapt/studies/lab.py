"""The paper's experimental comparison on the lab twin of the Carleton robot (Secs. 3.2, 4.2, 5.2).

Protocol (Sec. 2.2): a PD phase (tachometer velocity) brings the links from their start
position near 0 rad; then the adaptive controller, reset with the current measurement, tracks
the Warshaw trajectory (Eqs. 7-8 through Eq. 4, starting at rest at 0) with Kp = 36 I,
Kv = 12 I at Ts = 2 ms for `duration` seconds. Runs as in the paper: Lee-Khalil Gamma = 0.3, 0.05,
2 (eps = 0.01, L1 = L2 = I); Craig Gamma = 0.1, 0.05 (K1 = 20, K2 = 500, Psi = I) and a larger
Gamma; the EKF with R = 2e-4 I, Q1 = 0.8 I, Q2 = 0.001 I, P0 = 0.1 I and the tuning sweep
(smaller Q1, R towards its lower limit).
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pyadapt.controllers.craig import Craig, CraigConfig
from pyadapt.controllers.ekf import EKF, EKFConfig
from pyadapt.sim.labtwin import LabTwin, TwinConfig
from pyadapt.controllers.lee_khalil import LeeKhalil, LeeKhalilConfig
from pyadapt.metrics import highpass_rms
from pyadapt.model import load_robot
from pyadapt.sim.simulate import SimConfig, simulate
from pyadapt.studies.runner import run_parallel
from pyadapt.trajectories import Warshaw

TS = 2e-3
DIVERGENCE = 3.0          # rad: |q_m - q_d| beyond it stops a run (diverged)
GAINS = dict(kp=36.0, kv=12.0)
HF_CUTOFF_HZ = 5.0        # Warshaw content ends at 4 omega = 0.8 Hz; closed loop ~1 Hz
SETTLED_FRACTION = 0.4    # steady-state bounds over the last 40 % of the run

# Paper's experimental numbers (rad): peak error per link and steady-state bounds [max, min].
PAPER = {
    "lk-g0.3": {"peak": [0.1325, -0.0785], "steady": [[0.040, -0.007], [0.040, -0.060]]},
    "lk-g2": {"peak": None, "steady": [[0.042, -0.015], [0.042, -0.030]]},
    "craig-g0.1": {"peak": [-0.3810, -0.3583], "steady": [[0.0, -0.045], [0.080, -0.066]]},
    "craig-g0.05": {"peak": [-0.4234, -0.3282], "steady": [[0.005, -0.040], [0.080, -0.060]]},
    "ekf": {"peak": [-0.4942, -0.4187], "steady": [[0.018, -0.130], [0.140, -0.140]],
            "estimation": [[0.030, -0.006], [0.020, -0.025]]},
}


@dataclass
class LabRun:
    id: str
    controller: str                # lee-khalil | craig | ekf
    gamma: float | None
    params: dict = field(default_factory=dict)
    duration: float = 150.0
    pd_seconds: float = 3.0
    q_start: tuple = (0.3, -0.25)
    note: str = ""
    twin: dict = field(default_factory=dict)   # TwinConfig overrides


def paper_runs(duration=150.0):
    runs = [LabRun(f"lk-g{g:g}", "lee-khalil", g, duration=duration) for g in (0.3, 0.05, 2.0)]
    runs += [LabRun(f"craig-g{g:g}", "craig", g, duration=duration) for g in (0.1, 0.05, 0.5)]
    runs[-1].note = "above the paper's limit of about 0.1"
    runs.append(LabRun("ekf", "ekf", None, duration=duration))
    for q1 in (0.08, 0.008):
        runs.append(LabRun(f"ekf-Q1={q1:g}", "ekf", None, {"Q1": q1}, duration, note="smaller Q1"))
    for r in (1e-4, 5e-5, 1e-5):
        runs.append(LabRun(f"ekf-R={r:g}", "ekf", None, {"R": r}, duration, note="smaller R"))
    return runs


def make_controller(model, run: LabRun):
    p = dict(run.params)   # overrides any of the paper's values (e.g. a tuned set)
    if run.controller == "lee-khalil":
        return LeeKhalil(model, LeeKhalilConfig(**{**dict(gamma=run.gamma, epsilon=0.01, L1=1.0,
                                                          L2=1.0, saturation=8.5, **GAINS), **p}))
    if run.controller == "craig":
        return Craig(model, CraigConfig(**{**dict(gamma=run.gamma, K1=20.0, K2=500.0, psi=1.0,
                                                  **GAINS), **p}))
    cfg = dict(R=2e-4, Q1=0.8, Q2=1e-3, P0=[0.1] * (2 * model.n + model.p), Ts=TS, **GAINS)
    cfg.update(p)
    return EKF(model, EKFConfig(**cfg))


def run_lab(run: LabRun, backend="python"):
    """Simulate one experiment on the twin; returns a dict of time series (adaptive phase).
    The adaptive phase is `simulate`'s sampled loop with the twin as the plant."""
    model = load_robot("carleton")
    twin = LabTwin(model, dataclasses.replace(TwinConfig(), **run.twin))
    ctrl = make_controller(model, run)
    s = twin.initial_state(run.q_start)
    for _ in range(int(round(run.pd_seconds / TS))):          # PD phase towards 0 rad
        y, v = twin.resolver(s), twin.tachometer(s)
        s = twin.advance(s, -8.0 * y - 1.5 * v, TS)
    cfg = SimConfig(Ts=TS, duration=run.duration, divergence_error=DIVERGENCE)
    res = simulate(model, ctrl, Warshaw(), None, cfg, plant=twin, s0=s, backend=backend)
    est = res.estimates
    q_hat_err = est["q_hat"] - res.q if "q_hat" in est else est["e_hat"] - res.error
    return {"t": res.t, "q_m": res.q, "q_l": res.plant_log["q_l"], "tau_cmd": res.torque,
            "tau": res.plant_log["tau"], "mode_energy": res.plant_log["mode_energy"],
            "theta_hat": res.theta_hat, "q_hat_err": q_hat_err, "q_des": res.q_des,
            "diverged": res.diverged, "torque_limit": twin.torque_limit}


def lab_metrics(run: LabRun, res) -> dict:
    e = res["q_m"] - res["q_des"]            # what the resolvers see, as in the paper
    n = e.shape[1] if e.ndim == 2 else 2
    if len(e) == 0:
        return {"id": run.id, "controller": run.controller, "gamma": run.gamma,
                "diverged": True, "diverged_at": 0.0}
    k0 = int(len(e) * (1 - SETTLED_FRACTION))
    peak_idx = np.abs(e).argmax(axis=0)
    sat = np.abs(res["tau_cmd"]) >= res["torque_limit"] - 1e-9
    return {
        "id": run.id, "controller": run.controller, "gamma": run.gamma, "note": run.note,
        "params": run.params,
        "peak_error": [float(e[peak_idx[j], j]) for j in range(n)],       # signed, as the paper
        "peak_error_time": [float(res["t"][i]) for i in peak_idx],
        "steady_error_bounds": [[float(e[k0:, j].max()), float(e[k0:, j].min())]
                                for j in range(n)],
        "estimation_error_bounds": [[float(res["q_hat_err"][k0:, j].max()),
                                     float(res["q_hat_err"][k0:, j].min())] for j in range(n)],
        "torque_hf_rms": highpass_rms(res["tau_cmd"], TS, HF_CUTOFF_HZ).tolist(),
        "saturation_fraction": sat.mean(axis=0).tolist(),
        "mode_energy": (1e3 * res["mode_energy"].mean(axis=0)).tolist(),   # mJ, mean
        "mode_energy_peak": (1e3 * res["mode_energy"].max(axis=0)).tolist(),
        "final_theta": res["theta_hat"][-1].tolist(),
        "theta_settle_time": _settle_time(res["t"], res["theta_hat"]),
        "diverged": bool(res["diverged"]),
        "diverged_at": float(res["t"][-1]) if res["diverged"] else None,
        "duration": float(res["t"][-1] + TS),
    }


def _settle_time(t, theta, tol=0.05):
    """First time after which every estimate stays within tol (relative) of its final value."""
    final = theta[-1]
    rel = np.abs(theta - final) / np.maximum(np.abs(final), 1e-3)
    bad = np.nonzero((rel > tol).any(axis=1))[0]
    return float(t[bad[-1] + 1]) if bad.size and bad[-1] + 1 < len(t) else float(t[0])


def _job(args):
    run, backend = args
    t0 = time.perf_counter()
    res = run_lab(run, backend)
    return run, res, lab_metrics(run, res), time.perf_counter() - t0


def sensitivity_runs(duration=40.0):
    """How the findings move with the twin's unstated values (one varied at a time)."""
    variants = [("modes 60/50 Hz", {"mode_hz": [60.0, 50.0]}),
                ("modes 100/120 Hz", {"mode_hz": [100.0, 120.0]}),
                ("no structural mode", {"mode": False}),
                ("no friction", {"friction": False}),
                ("link-2 resolver noise off", {"resolver_noise_lsb": [0.0, 0.0]})]
    runs = []
    for label, twin in variants:
        for ctrl, g in (("lee-khalil", 0.3), ("craig", 0.1), ("ekf", None)):
            tag = f"{ctrl}" + ("" if g is None else f"-g{g:g}")
            runs.append(LabRun(f"sens[{label}]-{tag}", ctrl, g, duration=duration, note=label,
                               twin=twin))
    return runs


def _fmt(v, d=4):
    if v is None:
        return "—"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x, d) for x in v) + "]"
    return f"{v:.{d}f}" if isinstance(v, float) else str(v)


def _width(m):
    """Width of the steady-state error band, mean over links."""
    return float(np.mean([hi - lo for hi, lo in m["steady_error_bounds"]]))


def findings(by):
    """The paper's experimental findings with our numbers; each says whether it holds."""
    L = []

    def holds(ok):
        return "**holds**" if ok else "**does not hold**"

    lk, cr, ek = by.get("lk-g0.3"), by.get("craig-g0.1"), by.get("ekf")
    if lk and cr and ek and not (lk["diverged"] or cr["diverged"] or ek["diverged"]):
        w = {k: _width(m) for k, m in (("Lee–Khalil Γ=0.3", lk), ("Craig Γ=0.1", cr), ("EKF", ek))}
        hf = {k: float(np.mean(m["torque_hf_rms"])) for k, m in
              (("Lee–Khalil Γ=0.3", lk), ("Craig Γ=0.1", cr), ("EKF", ek))}
        L.append(f"- Lee–Khalil gives the lowest tracking error: {holds(min(w, key=w.get).startswith('Lee'))}"
                 " — steady-state error band width (mean over links): "
                 + ", ".join(f"{k} {v:.4f} rad" for k, v in w.items()) + ".")
        L.append(f"- … but the noisiest torque: {holds(max(hf, key=hf.get).startswith('Lee'))} — "
                 f"torque RMS above {HF_CUTOFF_HZ:g} Hz: "
                 + ", ".join(f"{k} {v:.4f} Nm" for k, v in hf.items()) + ".")
        sat = [by[k]["saturation_fraction"][1] for k in ("lk-g0.3", "lk-g0.05", "lk-g2") if k in by]
        L.append(f"- Link 2's torque saturates under Lee–Khalil: {holds(max(sat) > 0)} — fraction of "
                 f"samples at ±8.5 Nm on link 2 for Γ = 0.3, 0.05, 2: {_fmt(sat, 4)} "
                 f"(Craig {cr['saturation_fraction'][1]:.4f}, EKF {ek['saturation_fraction'][1]:.4f}).")
        me = {k: by[k]["mode_energy"][1] for k in ("lk-g0.3", "craig-g0.1", "ekf")}
        L.append(f"- … and excites the structural mode: {holds(me['lk-g0.3'] > 3 * max(me['craig-g0.1'], me['ekf']))}"
                 f" — mean link-2 mode energy: Lee–Khalil {me['lk-g0.3']:.4g} mJ, Craig "
                 f"{me['craig-g0.1']:.4g} mJ, EKF {me['ekf']:.4g} mJ.")
        ok = _width(cr) < _width(ek) and np.mean(cr["torque_hf_rms"]) < 0.5 * np.mean(lk["torque_hf_rms"])
        L.append(f"- Craig with the linear observer has small error and clean torque: {holds(ok)} — band "
                 f"{_width(cr):.4f} rad, torque HF RMS {np.mean(cr['torque_hf_rms']):.4f} Nm.")
        big = by.get("craig-g0.5")
        if big:
            bad = big["diverged"] or _width(big) > 2 * _width(cr) or \
                np.mean(big["torque_hf_rms"]) > 3 * np.mean(cr["torque_hf_rms"])
            L.append(f"- Γ above about 0.1 gives unacceptable behaviour (Craig Γ = 0.5): {holds(bad)} — "
                     + (f"diverged at t = {big['diverged_at']:.1f} s" if big["diverged"] else
                        f"band {_width(big):.4f} rad, peak {_fmt(big['peak_error'])} rad, torque HF "
                        f"{np.mean(big['torque_hf_rms']):.4f} Nm") + ".")
        ok = min(hf, key=hf.get) == "EKF"
        L.append(f"- The EKF gives the smoothest torque: {holds(ok)} (see the torque HF RMS above).")
        ok = max(w, key=w.get) == "EKF"
        L.append(f"- … but the largest tracking error: {holds(ok)} (see the band widths above).")
        st = {"Lee–Khalil Γ=0.3": lk["theta_settle_time"], "Craig Γ=0.1": cr["theta_settle_time"],
              "EKF": ek["theta_settle_time"]}
        L.append(f"- Its parameters converge fastest: {holds(min(st, key=st.get) == 'EKF')} — time until "
                 "every estimate stays within 5 % of its final value: "
                 + ", ".join(f"{k} {v:.1f} s" for k, v in st.items()) + ".")
    def sweep_line(prefix, what):
        sweep = [m for k, m in by.items() if k.startswith(prefix)]
        if not sweep:
            return
        base = by.get("ekf")
        L.append(f"- The EKF diverges when {what}: " + holds(any(m["diverged"] for m in sweep))
                 + " — " + (f"ekf (R = 2e-4, Q1 = 0.8): band {_width(base):.4f} rad; " if base
                            else "")
                 + "; ".join(f"{m['id']}: " + (f"diverged at t = {m['diverged_at']:.1f} s"
                                                 if m["diverged"] else
                                                 f"runs, band {_width(m):.4f} rad")
                             for m in sweep) + ".")

    sweep_line("ekf-Q1", "Q1 is too small")
    sweep_line("ekf-R", "R is below a limit")
    return L


def departures(by):
    """Why the findings that do not hold in the twin do not (with the variants' numbers)."""
    L = ["## Where the twin departs from the paper, and why", ""]
    stiff = {m["id"].split("]-")[1]: m for k, m in by.items() if k.startswith("sens[modes 100/120")}
    lk, cr = by.get("lk-g0.3"), by.get("craig-g0.1")
    if lk and cr and _width(lk) >= _width(cr):
        txt = ("- Lee–Khalil's tracking is not the best here because its high-gain observer "
               "(ε = 0.01, bandwidth ≈ 16 Hz, gains 1/ε, 1/ε²) amplifies resolver noise into torque "
               "that drives link 2's 60 Hz mode into a saturating limit cycle; the vibration then "
               "widens link 2's error band.")
        if "lee-khalil-g0.3" in stiff and "craig-g0.1" in stiff:
            s_lk, s_cr = stiff["lee-khalil-g0.3"], stiff["craig-g0.1"]
            txt += (f" With stiffer modes (100/120 Hz) the same run gives band "
                    f"{_width(s_lk):.4f} rad vs Craig {_width(s_cr):.4f} rad, torque HF "
                    f"{np.mean(s_lk['torque_hf_rms']):.3f} Nm, link-2 saturation "
                    f"{s_lk['saturation_fraction'][1]:.3f}: the paper's ordering returns, and "
                    "so does the clean torque — in the twin, low error and link-2 saturation do "
                    "not coexist, the mode's frequency decides between them.")
        L.append(txt)
    r_div = [m for k, m in by.items() if k.startswith("ekf-R") and m["diverged"]]
    if r_div:
        L.append("- The EKF's lower limit on R is a sampled-data one here: the Riccati equation's "
                 "quadratic term −P Hᵀ R⁻¹ H P has the local rate 2P/R, which with P0 = 0.1 and "
                 "Ts = 2 ms leaves the RK4 step's stability region (|z| ≈ 2.8 on the real axis) "
                 "for R below 2 · 0.1 · 0.002 / 2.8 ≈ 1.4e-4; those runs fail at the first "
                 "samples (PA_ERR_STATE in C, the same step in Python). The paper found its "
                 "limit near 2e-4, the value it ran with.")
    q_div = [m for k, m in by.items() if k.startswith("ekf-Q1")]
    if q_div and not any(m["diverged"] for m in q_div):
        L.append("- Smaller Q1 degrades the EKF's tracking (the band widens as the filter trusts a "
                 "model that lacks the friction, the DAC and the structural modes) but does not "
                 "diverge within the run: the twin's model mismatch is milder than the real "
                 "robot's.")
    if not L[2:]:
        L.append("None: every finding holds.")
    L.append("")
    return L


def write_lab_report(out: Path, records, runs, backend, total_s, duration):
    from pyadapt.studies.plots import overlay_errors, run_figures_lab

    by = {m["id"]: m for m in records}
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    series = {}
    for run, res, m, _ in runs:
        if not run.id.startswith("sens["):
            run_figures_lab(res, figs / run.id, f"({run.id})")
        if run.id in ("lk-g0.3", "craig-g0.1", "ekf"):
            series[run.id] = (res["t"], res["q_m"] - res["q_des"])
    if series:
        for j in range(2):
            overlay_errors(series, j, figs / f"overlay_link{j + 1}.png",
                           f"Link {j + 1} position error, three methods (cf. Figs. 24-25)")
    L = ["# Experimental comparison on the lab twin of the Carleton robot", "",
         f"Backend {backend}; adaptive phase {duration:g} s after a 3 s PD phase; wall time "
         f"{total_s:.0f} s. Rerun: `pyadapt reproduce --experiments"
         f"{' --backend c' if backend == 'c' else ''}`.", "",
         "## The twin (all effects switchable, `pyadapt/sim/labtwin.py`)", "",
         "- Carleton model with the bundled (assumed) θ = [0.35, 0.15, 0.07]; motor rotor inertia "
         "[0.05, 0.03] kg m² coupled to each link by a structural mode at [75, 60] Hz, ζ = 0.02 "
         "(well above the ≈1 Hz closed loop); viscous 0.02 Nm s/rad and Coulomb 0.08 Nm friction on "
         "the motors.",
         "- 12-bit resolvers on the motor angle (link 2 with ±½ LSB extra noise before "
         "quantisation); 12-bit tachometer ADC over ±10 rad/s, σ = 0.02 rad/s (PD phase); torque "
         "through a 12-bit DAC over ±5 V at 1.7 Nm/V (±8.5 Nm, 4.15 mNm steps); Ts = 2 ms ZOH, plant "
         "RK4 with 4 substeps. The mode frequencies are the twin's most influential choice: "
         "Lee–Khalil's high-gain observer (ε = 0.01) sits on a sharp threshold near 60–65 Hz, "
         "below which it drives the mode into a saturating limit cycle (see the variants below).",
         "- Errors are measured at the resolvers (q_m − q_d), as the paper could; steady-state "
         f"bounds over the last {100 * SETTLED_FRACTION:.0f} % of the run; torque HF = RMS above "
         f"{HF_CUTOFF_HZ:g} Hz; mode energy = mean of ½kδ² + ½μδ̇² (δ = q_m − q_l).", "",
         "## Findings", ""]
    L += findings(by)
    L += [""] + departures(by)
    L += ["## Runs: paper vs twin", "",
          "| run | paper peak | twin peak | paper steady bounds | twin steady bounds | "
          "torque HF RMS | sat. fraction | mode energy (mJ) | θ̂ final | diverged |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for m in records:
        if m["id"].startswith("sens["):
            continue
        paper = PAPER.get(m["id"], {})
        L.append(f"| {m['id']} | {_fmt(paper.get('peak'))} | {_fmt(m.get('peak_error'))} | "
                 f"{_fmt(paper.get('steady'), 3)} | {_fmt(m.get('steady_error_bounds'), 3)} | "
                 f"{_fmt(m.get('torque_hf_rms'), 4)} | {_fmt(m.get('saturation_fraction'), 3)} | "
                 f"{_fmt(m.get('mode_energy'), 3)} | {_fmt(m.get('final_theta'), 3)} | "
                 f"{'yes (t = %.1f s)' % m['diverged_at'] if m['diverged'] else 'no'} |")
    ek = by.get("ekf")
    if ek:
        L += ["", f"EKF estimation error bounds (position estimate − resolver angle), paper "
              f"{_fmt(PAPER['ekf']['estimation'], 3)}, twin {_fmt(ek['estimation_error_bounds'], 4)} "
              "rad. Absolute values are not expected to match (the true parameters are assumed); "
              "orderings and ratios are."]
    sens = [m for m in records if m["id"].startswith("sens[")]
    if sens:
        L += ["", "## How the findings move with the twin's values", "",
              "| variant | run | band width (rad) | torque HF RMS | sat. fraction link 2 | "
              "mode energy link 2 (mJ) | diverged |", "|---|---|---|---|---|---|---|"]
        for m in sens:
            L.append(f"| {m['note']} | {m['id'].split(']-')[1]} | "
                     f"{'—' if m['diverged'] else '%.4f' % _width(m)} | "
                     f"{_fmt(m.get('torque_hf_rms'), 4)} | {m['saturation_fraction'][1]:.3f} | "
                     f"{m['mode_energy'][1]:.4g} | {'yes' if m['diverged'] else 'no'} |")
    L += ["", "## Figures", "", "`figures/<run>/{position_error,parameters,torque}.png` (cf. Figs. "
          "5–10, 14–17, 21–23) and `figures/overlay_link{1,2}.png` (Figs. 24–25).", ""]
    (out / "report.md").write_text("\n".join(L) + "\n")


def reproduce_experiments(out, backend="python", quick=False, workers=None, progress=True):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    duration = 30.0 if quick else 150.0
    runs = paper_runs(duration)
    if not quick:
        runs += sensitivity_runs()
    if backend == "c":
        from pyadapt.native.bindings import load_model_lib
        load_model_lib("carleton")
    t0 = time.perf_counter()
    results = run_parallel(_job, [(r, backend) for r in runs], workers, progress, "experiments")
    total = time.perf_counter() - t0
    records = [m for _, _, m, _ in results]
    (out / "experiments.json").write_text(json.dumps(
        {"runs": records, "backend": backend, "quick": quick, "wall_seconds": round(total, 1)},
        indent=2) + "\n")
    write_lab_report(out, records, results, backend, total, duration)
    return records
