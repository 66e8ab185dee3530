"""Parameter sets of serial robots: standard, physical (the standard set, kept physically
consistent by the controllers: modelgen.physical), base (minimal identifiable) or a named subset.

Slots are the per-joint quantities the dynamics are linear in: the 10 standard parameters
`<joint>_{m, mx, my, mz, ixx, ixy, iyy, ixz, iyz, izz}` of the body moved by the joint (about
its frame origin, in its own frame) and, when enabled, `<joint>_ia` (rotor inertia),
`<joint>_fv` (viscous) and `<joint>_fc` (Coulomb friction).

Base parameters (Gautier's numeric method): the standard regressor W is sampled at seeded random
states and stacked; columns are taken greedily in a fixed priority order and kept when their
residual after orthogonalisation against the kept ones (an incremental QR, Gram-Schmidt twice)
exceeds RANK_TOL relative to the column's norm. With W_d = W_i K for the dropped columns,
tau = W theta = W_i (theta_i + K theta_d): each base parameter is a kept standard parameter
plus the grouped ones, theta_b = theta_i + K theta_d. The graph of the base model is the
standard RNEA with the dropped slots set to 0 and the kept slots replaced by theta_b.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .chain import STANDARD_NAMES, Chain
from .errors import SpecError

RANK_TOL = 1e-7        # relative residual below which a column is dependent
K_DIGITS = 12          # significant digits kept in the grouping coefficients
SAMPLES_SEED = 20260412
# greedy priority within a body: inertia about the axis first, masses last, so grouped terms
# land on the conventional representatives (ZZR, XXR = XX - YY, MXR, MYR of Khalil)
PRIORITY = ("izz", "ixx", "ixy", "ixz", "iyz", "mx", "my", "iyy", "mz", "m", "ia", "fv", "fc")


@dataclass(frozen=True)
class Slot:
    body: int
    quantity: str

    def name(self, chain: Chain) -> str:
        return f"{chain.bodies[self.body].joint}_{self.quantity}"


@dataclass(frozen=True)
class ParameterSet:
    mode: str                    # "standard" | "physical" | "base" | "list"
    chain: Chain
    extras: tuple                # enabled extra quantities, e.g. ("ia", "fv")
    slots: tuple                 # all slots (standard order)
    true_slots: tuple            # true value of each slot
    source: tuple                # per slot: index into theta, or None (fixed value)
    fixed: tuple                 # per slot: value used when source is None
    names: tuple                 # theta names
    true: tuple                  # theta true values
    groups: tuple                # per theta: ((coefficient, slot name), ...) theta = sum
    rank: dict                   # QR rank report (base mode)

    def link_values(self, theta):
        """Per body: 10 standard values and an extras dict, each a float or theta[k]."""
        n = self.chain.n
        params = [[0.0] * 10 for _ in range(n)]
        extras = [{} for _ in range(n)]
        for slot, src, val in zip(self.slots, self.source, self.fixed):
            value = theta[src] if src is not None else float(val)
            if slot.quantity in STANDARD_NAMES:
                params[slot.body][STANDARD_NAMES.index(slot.quantity)] = value
            else:
                extras[slot.body][slot.quantity] = value
        return params, extras

    def report(self) -> list:
        """The map theta -> standard parameters, for model.json and the build output."""
        return [{"name": name, "terms": [[c, s] for c, s in terms]}
                for name, terms in zip(self.names, self.groups)]


def all_slots(chain: Chain, extras) -> list:
    return [Slot(i, q) for i in range(chain.n) for q in STANDARD_NAMES + tuple(extras)]


def slot_true(chain: Chain, slot: Slot) -> float:
    body = chain.bodies[slot.body]
    if slot.quantity in STANDARD_NAMES:
        return float(body.pi[STANDARD_NAMES.index(slot.quantity)])
    return float(body.extras.get(slot.quantity, 0.0))


def sampled_regressor(chain: Chain, extras, samples: int | None = None) -> np.ndarray:
    """Stacked standard regressor W at seeded random states (columns as in all_slots)."""
    from .rnea import standard_regressor_function

    n = chain.n
    fn = standard_regressor_function(chain, extras)
    cols = n * (10 + len(extras))
    samples = samples or max(40, 3 * cols // n)
    rng = np.random.default_rng(SAMPLES_SEED)
    rows = []
    for _ in range(samples):
        q = rng.uniform(-np.pi, np.pi, n)
        qd = rng.uniform(-2.0, 2.0, n)
        qdd = rng.uniform(-2.0, 2.0, n)
        rows.append(np.array(fn(q, qd, qdd)))
    return np.vstack(rows)


def _greedy_qr(W, order, tol):
    """Kept and dropped column indices (in `order`), with relative residuals."""
    norms = np.linalg.norm(W, axis=0)
    scale = norms.max() if norms.size else 1.0
    basis, kept, dropped = [], [], []
    residuals = {}
    for j in order:
        col = W[:, j]
        if norms[j] <= 1e-12 * scale:
            dropped.append(j)
            residuals[j] = 0.0
            continue
        r = col / norms[j]
        for _ in range(2):
            for b in basis:
                r = r - (b @ r) * b
        rel = float(np.linalg.norm(r))
        residuals[j] = rel
        if rel > tol:
            basis.append(r / rel)
            kept.append(j)
        else:
            dropped.append(j)
    return kept, dropped, residuals


def _round(x):
    if abs(x) < 1e-10:
        return 0.0
    return float(f"{x:.{K_DIGITS}g}")


def build_parameter_set(path, chain: Chain, mode, extras) -> ParameterSet:
    """Choose theta for `mode` ("standard", "base" or a list of slot names)."""
    slots = all_slots(chain, extras)
    names = [s.name(chain) for s in slots]
    true_slots = [slot_true(chain, s) for s in slots]
    if mode in ("standard", "physical"):   # physical: the standard set, kept consistent
        return ParameterSet(mode, chain, tuple(extras), tuple(slots), tuple(true_slots),
                            tuple(range(len(slots))), tuple([0.0] * len(slots)), tuple(names),
                            tuple(true_slots), tuple(((1.0, nm),) for nm in names), {})
    W = sampled_regressor(chain, extras)
    if isinstance(mode, list):
        index = {nm: k for k, nm in enumerate(names)}
        chosen = []
        for i, nm in enumerate(mode):
            if not isinstance(nm, str) or nm not in index:
                raise SpecError(path, f"model.parameters[{i}]", f"{nm!r} is not a link quantity "
                                f"(expected <joint>_<{'|'.join(STANDARD_NAMES + tuple(extras))}>"
                                f", e.g. {names[0]!r})")
            if index[nm] in chosen:
                raise SpecError(path, f"model.parameters[{i}]", f"{nm!r} is listed twice")
            chosen.append(index[nm])
        kept, dropped, res = _greedy_qr(W, chosen, RANK_TOL)
        if dropped:
            bad = names[dropped[0]]
            raise SpecError(path, "model.parameters", f"{bad!r} is not identifiable together "
                            f"with the others listed (relative QR residual {res[dropped[0]]:.1e}"
                            f" <= {RANK_TOL:g}): its regressor column is zero or a combination")
        source = [None] * len(slots)
        for k, j in enumerate(chosen):
            source[j] = k
        return ParameterSet("list", chain, tuple(extras), tuple(slots), tuple(true_slots),
                            tuple(source), tuple(true_slots), tuple(names[j] for j in chosen),
                            tuple(true_slots[j] for j in chosen),
                            tuple(((1.0, names[j]),) for j in chosen), {})
    # base parameters
    order = sorted(range(len(slots)),
                   key=lambda j: (slots[j].body, PRIORITY.index(slots[j].quantity)))
    kept, dropped, res = _greedy_qr(W, order, RANK_TOL)
    kept.sort()
    Wi, Wd = W[:, kept], W[:, dropped]
    K = np.linalg.lstsq(Wi, Wd, rcond=None)[0] if dropped else np.zeros((len(kept), 0))
    err = np.linalg.norm(Wi @ K - Wd) / max(np.linalg.norm(Wd), 1e-300) if dropped else 0.0
    if err > 1e-6:
        raise SpecError(path, "model.parameters", f"base parameters: the dropped columns are not "
                        f"exact combinations of the kept ones (relative error {err:.1e})")
    K = np.vectorize(_round)(K) if dropped else K
    base_names, base_true, groups = [], [], []
    for r, j in enumerate(kept):
        terms = [(1.0, names[j])] + [(float(K[r, c]), names[d])
                                     for c, d in enumerate(dropped) if K[r, c] != 0.0]
        base_names.append(names[j] + ("_r" if len(terms) > 1 else ""))
        base_true.append(_round(sum(c * true_slots[names.index(s)] for c, s in terms)))
        groups.append(tuple(terms))
    source = [None] * len(slots)
    for r, j in enumerate(kept):
        source[j] = r
    kept_res = [res[j] for j in kept]
    drop_res = [res[j] for j in dropped]
    rank = {"method": "greedy QR (Gram-Schmidt twice) on the stacked standard regressor",
            "samples": int(W.shape[0] // chain.n), "seed": SAMPLES_SEED, "tolerance": RANK_TOL,
            "standard": len(slots), "base": len(kept),
            "min_kept_residual": float(f"{min(kept_res):.2g}") if kept_res else None,
            "max_dropped_residual": float(f"{max(drop_res):.2g}") if drop_res else None}
    return ParameterSet("base", chain, tuple(extras), tuple(slots), tuple(true_slots),
                        tuple(source), tuple([0.0] * len(slots)), tuple(base_names),
                        tuple(base_true), tuple(groups), rank)
