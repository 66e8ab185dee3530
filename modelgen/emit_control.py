"""C glue for the controller steps: <name>_control.h and <name>_control.c.

The controllers' logic is hand-written once, robot-agnostic, in csrc/pa_control_impl.h; this
module emits only the name-prefixed structs (fixed sizes from n and p), the prototypes and the
macro bindings of the template to the robot's model kernels, plus the spec's parameter data.
The header's declarations between `cffi:begin` and `cffi:end` use literal array sizes so that
pyadapt.native.bindings can hand them to cffi unchanged.
"""
from __future__ import annotations

from .config_schema import SCHEMAS
from .physical import layout as physical_layout
from .specs import Spec


def _fields(real, schema, sizes, name) -> str:
    """A config struct's members from its modelgen.config_schema table, each with its doc,
    valid range, unit and typical value."""
    lines = []
    for f in schema:
        if f.size in ("long", "int"):
            decl = f"{f.size} {f.name};"
        elif f.size:
            decl = f"{real} {f.name}[{sizes[f.size]}];"
        else:
            decl = f"{real} {f.name};"
        text = "; ".join([f.doc, *([f"valid {f.valid}"] if f.valid else []),
                          *([f"unit {f.unit}"] if f.unit != "-" else []),
                          f"typical {f.typical.format(name=name)}"])
        lines.append(f"    {decl}{' ' * max(1, 28 - len(decl))}/* {text} */")
    return "\n".join(lines)


def control_header(spec: Spec) -> str:
    nm, r = spec.name, f"{spec.name}_real"
    n, p = spec.n, spec.p
    nx = 2 * n + p
    sizes = {"N": n, "P": p, "NX": nx}
    lk, craig, ekf = (_fields(r, SCHEMAS[k], sizes, nm) for k in ("lk", "craig", "ekf"))
    step_args = (f"const {r} y[], const {r} q_d[], const {r} qd_d[], const {r} qdd_d[], "
                 f"{r} tau[]")
    sim_args = (f"long steps, int substeps, const {r} theta[], const {r} theta_after[], "
                f"long switch_step, const {r} ref[], "
                f"const {r} noise[], {r} lsb, const {r} fault[], const unsigned char hold[], "
                f"const {r} q0[], {r} divergence, {r} log_q[], {r} log_qd[], {r} log_tau[], "
                f"long z_every, {r} log_z[], int log_status[]")
    N = nm.upper()
    return f"""#ifndef {N}_CONTROL_H
#define {N}_CONTROL_H

/* Sampled-data steps of the paper's three controllers for {nm} (n = {n}, p = {p}).
 * Semantics and fault rules: csrc/pa_step.h; status codes: csrc/pa_status.h. All structs are fixed-size
 * and caller-owned; nothing is allocated. Call *_init once (it validates the config and resets),
 * *_reset(y0, ...) with the first measurement, then *_step once per sample. The state vector z
 * is readable for logging: Lee-Khalil z = [e_hat, edot_hat, theta_hat], Craig z = [q_hat,
 * qd_hat, theta_hat], EKF z = [x_hat (q, qd, theta), P (row-major)]. */

#include "{nm}_model.h"
#include "pa_status.h"
#include "pa_integrator.h"

/* cffi:begin */
/* Measurement gate and fault recovery state, the same in every controller (csrc/pa_step.h). */
typedef struct {{
    {r} y_last[{n}];            /* last accepted measurement (the gravity hold position) */
    {r} theta_good[{p}];        /* theta at the start of the last normal step */
    {r} y_raw[{n}];             /* the previous raw sample (stuck-sensor check) */
    {r} ref_at_change[{n}];     /* q_d when y_i was last explained (changed, or waited for) */
    unsigned long reject_run[{n}];  /* consecutive rejected samples per joint */
    unsigned long same_run[{n}];    /* consecutive samples with y_i unchanged */
    int stuck[{n}];             /* 1: froze while trusted, not live since */
    int lost[{n}];              /* 1: a non-finite sample since the last accepted one */
    unsigned long fail_run;     /* consecutive steps whose state update failed */
    unsigned long hold_run;     /* samples the adaptation stays frozen after a clip */
    unsigned long outliers;     /* samples with a rejected joint (PA_WARN_OUTLIER) */
    unsigned long recoveries;   /* re-initialisations from the measurement */
}} {nm}_guard;

typedef struct {{
{lk}
}} {nm}_lk_config;

typedef struct {{
    {nm}_lk_config cfg;
    {r} z[{2 * n + p}];
    {r} gain1[{n}];             /* L1 / eps, set by init (Eq. 11) */
    {r} gain2[{n}];             /* L2 / eps^2, set by init (Eq. 12) */
    {r} zoh[{8 * n}];            /* per joint Phi (2x2), Gamma (2x2) of the exact discretisation
                                   of Eqs. (11)-(12), set by init (PA_INTEGRATOR_DISCRETE) */
    {nm}_guard guard;
    unsigned long steps;
    unsigned long errors;
}} {nm}_lk;

typedef struct {{
{craig}
}} {nm}_craig_config;

typedef struct {{
    {nm}_craig_config cfg;
    {r} z[{2 * n + p}];
    {r} zoh[{8 * n}];            /* per joint Phi (2x2), Gamma (2x2) of the exact discretisation
                                   of Eq. (17), set by init (PA_INTEGRATOR_DISCRETE) */
    {nm}_guard guard;
    unsigned long steps;
    unsigned long errors;
}} {nm}_craig;

typedef struct {{
{ekf}
}} {nm}_ekf_config;

typedef struct {{
    {nm}_ekf_config cfg;
    {r} z[{nx + nx * nx}];
    {nm}_guard guard;
    unsigned long steps;
    unsigned long errors;
    unsigned long cov_events;   /* steps after which P was not positive definite */
    unsigned long cov_run;      /* of them in a row */
}} {nm}_ekf;

/* The spec's true parameters, initial estimates, bounds and actuator limits (<= 0: none). */
void {nm}_spec_parameters({r} theta_true[], {r} theta_initial[], {r} lower[], {r} upper[],
                          {r} torque_limit[]);

int {nm}_lk_init({nm}_lk *c, const {nm}_lk_config *cfg);
int {nm}_lk_reset({nm}_lk *c, const {r} y0[], const {r} q_d0[]);
int {nm}_lk_step({nm}_lk *c, {step_args});
int {nm}_craig_init({nm}_craig *c, const {nm}_craig_config *cfg);
int {nm}_craig_reset({nm}_craig *c, const {r} y0[]);
int {nm}_craig_step({nm}_craig *c, {step_args});
int {nm}_ekf_init({nm}_ekf *c, const {nm}_ekf_config *cfg);
int {nm}_ekf_reset({nm}_ekf *c, const {r} y0[]);
int {nm}_ekf_step({nm}_ekf *c, {step_args});

/* Plant of Eq. (1) at theta: `substeps` RK4 steps of length h with the torque held. */
void {nm}_plant_step({r} q[], {r} qd[], const {r} tau[], const {r} theta[], {r} h, int substeps);
/* Closed loop in sampled mode with sensor faults and a plant change at switch_step (see
 * closed_loop in csrc/pa_closed_loop.h). */
long {nm}_lk_simulate({nm}_lk *c, {sim_args});
long {nm}_craig_simulate({nm}_craig *c, {sim_args});
long {nm}_ekf_simulate({nm}_ekf *c, {sim_args});
/* cffi:end */

#endif /* {N}_CONTROL_H */
"""


def _array(values):
    return ", ".join(f"PA_R({float(v)!r})" for v in values)


def _physical_block(spec: Spec) -> str:
    """The projection's tables for `parameters = "physical"` (csrc/pa_physical.h); else empty."""
    lay = physical_layout(spec.parameter_set)
    if lay is None:
        return ""
    ints = ", ".join(str(i) for i in lay.at)
    lines = ["/* parameters = \"physical\": per body, theta index of m, eigenvalue floor of its",
             " * pseudo-inertia and mass floor (modelgen/physical.py) */",
             "#define PA_PHYSICAL 1",
             f"#define PA_PHYS_LINKS {len(lay.at)}",
             f"#define PA_PHYS_NONNEG {len(lay.nonneg)}",
             f"static const int pa_phys_at[PA_PHYS_LINKS] = {{{ints}}};",
             f"static const pa_real pa_phys_eps[PA_PHYS_LINKS] = {{{_array(lay.eps)}}};",
             f"static const pa_real pa_phys_mass_min[PA_PHYS_LINKS] = "
             f"{{{_array(lay.mass_min)}}};"]
    if lay.nonneg:
        lines.append(f"static const int pa_phys_nonneg[PA_PHYS_NONNEG] = "
                     f"{{{', '.join(str(i) for i in lay.nonneg)}}};")
    return "\n".join(lines) + "\n"


def control_source(spec: Spec) -> str:
    nm, N, r = spec.name, spec.name.upper(), f"{spec.name}_real"
    limits = spec.torque_limit or [0.0] * spec.n
    params = spec.parameters
    return f"""#include "{nm}_control.h"
#include <float.h>
#include <math.h>
#include <string.h>

typedef {r} pa_real;
#define PA_R(x) {N}_R(x)
#define PA_SQRT(x) {N}_SQRT(x)
#define PA_RINT(x) {N}_RINT(x)
#ifdef {N}_REAL_FLOAT
#define PA_REAL_HUGE FLT_MAX
#else
#define PA_REAL_HUGE DBL_MAX
#endif
#define PA_N {N}_N
#define PA_P {N}_P
#define PA_NX {N}_NX
#define PA_NW {N}_NW
#define PA_FN(x) {nm}_##x
#define PA_GRAVITY {nm}_gravity
#define PA_PRODUCTS_DYNAMICS {nm}_products_dynamics
#define PA_REGRESSOR_TRANSPOSE_MINV {nm}_regressor_transpose_minv
#define PA_MODEL_TORQUE {nm}_model_torque
#define PA_EKF_F {nm}_ekf_f
#define PA_EKF_MODEL {nm}_ekf_model
{_physical_block(spec)}#include "pa_linalg.h"
#include "pa_control_impl.h"

void {nm}_spec_parameters({r} theta_true[], {r} theta_initial[], {r} lower[], {r} upper[],
                          {r} torque_limit[])
{{
    static const {r} t[{N}_P] = {{{_array(p.true for p in params)}}};
    static const {r} i0[{N}_P] = {{{_array(p.initial for p in params)}}};
    static const {r} lo[{N}_P] = {{{_array(p.bounds[0] for p in params)}}};
    static const {r} hi[{N}_P] = {{{_array(p.bounds[1] for p in params)}}};
    static const {r} lim[{N}_N] = {{{_array(limits)}}};
    memcpy(theta_true, t, sizeof t);
    memcpy(theta_initial, i0, sizeof i0);
    memcpy(lower, lo, sizeof lo);
    memcpy(upper, hi, sizeof hi);
    memcpy(torque_limit, lim, sizeof lim);
}}
"""
