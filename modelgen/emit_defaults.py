"""`<name>_defaults.{h,c}`: the model-based gains (modelgen/gains.py) as C initialisers.

`<name>_<ctrl>_default_config(cfg)` zero-fills the config struct, then sets every field that a
gain rule gives from a table of (field, value) rows (`GainSet.c_fields`), so a field added to
the struct later is zero until its rule is one more row. A separate file from the control glue:
the numbers change with the rules, the glue with the controller code.
"""
from __future__ import annotations

import numpy as np

from .config_schema import integer_fields
from .gains import GainSet, joint_ranges

KINDS = ("lk", "craig", "ekf")
INT_FIELDS = integer_fields()


def _literal(N, value):
    return f"{N}_R({float(value)!r})"


def _body(gs: GainSet, kind: str, N: str, r: str) -> list:
    statics, sets = [], []
    for fld, value in gs.c_fields(kind):
        if fld in INT_FIELDS:
            sets.append(f"    cfg->{fld} = {int(value)};")
        elif np.ndim(value) == 0:
            sets.append(f"    cfg->{fld} = {_literal(N, value)};")
        else:
            vals = ", ".join(_literal(N, v) for v in np.ravel(value))
            statics.append(f"    static const {r} {fld}[{len(np.ravel(value))}] = {{{vals}}};")
            sets.append(f"    memcpy(cfg->{fld}, {fld}, sizeof {fld});")
    return statics + ["    memset(cfg, 0, sizeof *cfg);   /* fields without a rule: zero */"] + sets


def defaults_header(gs: GainSet) -> str:
    nm, N, r = gs.name, gs.name.upper(), f"{gs.name}_real"
    protos = "\n".join(f"void {nm}_{k}_default_config({nm}_{k}_config *cfg);" for k in KINDS)
    ts_ns = int(round(gs.Ts * 1e9))
    return f"""#ifndef {N}_DEFAULTS_H
#define {N}_DEFAULTS_H

/* Model-based default configurations of the three controllers for {nm}: gains from the
 * spec's mass matrix at the initial estimates (sampled over the joint ranges), its sample
 * time, encoder resolution and torque limits (rules: modelgen/gains.py, docs/gains.md), plus
 * the spec's initial estimates, bounds and limits. `pyadapt gains` prints the same numbers
 * and writes them as an experiment file; `pyadapt tune` improves on them. */

#include "{nm}_control.h"

#define {N}_DEFAULT_TS_NS {ts_ns}L      /* the sample time the defaults are for: {gs.Ts!r} s */
#define {N}_ENCODER_BITS {gs.encoder_bits}          /* position resolution 2 pi / 2^bits */

/* Every field of *cfg is set: the rule's value, or zero where no rule applies. */
{protos}
/* A test motion inside the joint ranges: centre of each range and a square-wave amplitude
 * (a quarter of the range, at most 0.5). */
void {nm}_default_reference({r} centre[], {r} amplitude[]);

#endif /* {N}_DEFAULTS_H */
"""


def defaults_source(gs: GainSet, spec) -> str:
    nm, N, r = gs.name, gs.name.upper(), f"{gs.name}_real"
    parts = [f'#include "{nm}_defaults.h"', "#include <string.h>", ""]
    for kind in KINDS:
        parts += [f"void {nm}_{kind}_default_config({nm}_{kind}_config *cfg)", "{",
                  *_body(gs, kind, N, r), "}", ""]
    ranges = joint_ranges(spec)
    centre = 0.5 * (ranges[:, 0] + ranges[:, 1])
    amp = np.minimum(0.25 * (ranges[:, 1] - ranges[:, 0]), 0.5)
    parts += [f"void {nm}_default_reference({r} centre[], {r} amplitude[])", "{",
              f"    static const {r} c[{N}_N] = {{{', '.join(_literal(N, v) for v in centre)}}};",
              f"    static const {r} a[{N}_N] = {{{', '.join(_literal(N, v) for v in amp)}}};",
              "    memcpy(centre, c, sizeof c);", "    memcpy(amplitude, a, sizeof a);", "}", ""]
    return "\n".join(parts)
