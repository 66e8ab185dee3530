"""cffi (API mode) bindings to the generated C of a robot.

`load_model_lib(name, real="double")` compiles `generated/<name>/*.c` with `csrc/` into a
Python extension on first use and caches it under `build/native/` (or `$PYADAPT_CACHE`),
keyed by a hash of the sources, the real type and the compiler flags. The extension exposes
the model kernels (README, "modelgen"); `ModelKernels` wraps them with numpy arrays.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from modelgen.config_schema import integer_fields

from pyadapt.paths import CSRC, GENERATED, cache_dir
# -O3 vectorises the EKF covariance loops; PYADAPT_CFLAGS overrides the optimisation flags (the
# strict-warning build of the generated C is tested separately); PYADAPT_MARCH=<cpu> adds
# -march=<cpu> (e.g. x86-64-v3 for AVX2 + FMA, native): the extension then runs only on such CPUs
CFLAGS = ["-std=c99", *os.environ.get("PYADAPT_CFLAGS", "-O3").split()]
INTEGER_FIELDS = integer_fields()   # config fields of C type int or long


def march_flags(march: str | None) -> tuple:
    """The extra compiler flags of a build flavour: () or ("-march=<cpu>",)."""
    if not march:
        return ()
    if not re.fullmatch(r"[A-Za-z0-9_.+-]+", march):
        raise ValueError(f"expected a CPU name such as x86-64-v3 or native, got {march!r}")
    return (f"-march={march}",)


try:
    MARCH = march_flags(os.environ.get("PYADAPT_MARCH"))
except ValueError as exc:
    raise ValueError(f"PYADAPT_MARCH: {exc}") from None


def build_label(extra_cflags: tuple = ()) -> str:
    """The optimisation flags of a cffi build, as `pyadapt bench` prints them."""
    return " ".join([*CFLAGS[1:], *MARCH, *extra_cflags])

_PROTOTYPE = re.compile(r"^(?:void|int) [a-z0-9_]+\(.*\);$")
_DEFINE = re.compile(r"^#define ([A-Z0-9_]+) (\d+)\b")


_CFFI_BLOCK = re.compile(r"/\* cffi:begin \*/(.*?)/\* cffi:end \*/", re.S)


def _cdef(name: str, real: str, headers: list[Path]) -> str:
    lines = [f"typedef {real} {name}_real;"]
    for header in headers:
        text = header.read_text()
        block = _CFFI_BLOCK.search(text)
        if block:  # declarations written for cffi (literal array sizes)
            lines.append(block.group(1))
            continue
        # join prototypes spread over several lines
        text = re.sub(r",\s*\n\s*", ", ", text)
        for line in text.splitlines():
            line = line.strip()
            if _PROTOTYPE.match(line):
                lines.append(line)
            m = _DEFINE.match(line)
            if m:
                lines.append(f"#define {m.group(1)} {m.group(2)}")
    return "\n".join(lines)


def load_model_lib(name: str, real: str = "double", generated: Path | None = None,
                   extra_cflags: tuple = ()):
    """Compile (once) and import the cffi extension of robot `name`; returns (ffi, lib)."""
    if real not in ("double", "float"):
        raise ValueError(f"real must be 'double' or 'float', got {real!r}")
    import cffi

    gen = Path(generated or GENERATED) / name
    if not gen.is_dir():
        raise FileNotFoundError(f"{gen}: no generated code for robot {name!r} "
                                f"(run `modelgen build`)")
    sources = sorted(gen.glob("*.c"))
    headers = sorted(gen.glob("*.h"))
    csrc_files = sorted(CSRC.glob("*.[ch]"))
    digest = hashlib.sha256()
    for f in sources + headers + csrc_files:
        digest.update(f.name.encode() + b"\0" + f.read_bytes())
    digest.update(f"{real} {CFLAGS} {MARCH} {extra_cflags} {cffi.__version__} "
                  f"{sys.version}".encode())
    modname = f"_pyadapt_{name}_{real}_{digest.hexdigest()[:16]}"
    N = name.upper()
    out = cache_dir()
    out.mkdir(parents=True, exist_ok=True)
    existing = list(out.glob(f"{modname}.*.so")) + list(out.glob(f"{modname}.so"))
    if not existing:
        ffi = cffi.FFI()
        r = f"{name}_real"
        bench_cdef = "\n".join(
            ["void pa_timer_overhead_ns(long n, long long ns[]);"]
            + [f"long {name}_{c}_bench({name}_{c} *c, long steps, const {r} y[], const {r} ref[], "
               f"long long ns[]);" for c in ("lk", "craig", "ekf")]
            + [f"long long {name}_inverse_dynamics_bench(long calls, long count, const {r} q[], "
               f"const {r} qd[], const {r} qdd[], {r} *checksum);",
               f"void {name}_noop_kernel(const {r} q[], const {r} qd[], const {r} qdd[], "
               f"{r} tau[]);"])
        ffi.cdef(_cdef(name, real, headers) + "\n" + bench_cdef)
        macros = [(f"{N}_REAL_FLOAT", None)] if real == "float" else []
        # the extension also carries the step-time harness (hosted builds only)
        includes = "\n".join(f'#include "{h.name}"' for h in headers) + f"""
typedef {r} pa_real;
#define PA_N {N}_N
#define PA_FN(x) {name}_##x
#include "pa_bench_impl.h"
"""
        ffi.set_source(modname, includes, sources=[str(s) for s in sources],
                       include_dirs=[str(gen), str(CSRC)], define_macros=macros,
                       extra_compile_args=CFLAGS + list(MARCH) + list(extra_cflags),
                       libraries=["m"])
        # a private build folder and an atomic rename: several processes may build at once
        tmp = Path(tempfile.mkdtemp(prefix=f"tmp_{modname}_", dir=out))
        try:
            built = Path(ffi.compile(tmpdir=str(tmp), verbose=False))
            final = out / built.name
            os.replace(built, final)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        existing = [final]
    spec = importlib.util.spec_from_file_location(modname, existing[0])
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.ffi, module.lib


class ModelKernels:
    """numpy wrapper of a robot's generated model kernels (same call shapes as RobotModel)."""

    def __init__(self, name: str, real: str = "double", generated: Path | None = None):
        self.name = name
        self.ffi, self.lib = load_model_lib(name, real, generated)
        self.dtype = np.float64 if real == "double" else np.float32
        self.ctype = f"{name}_real *"
        self.n = getattr(self.lib, f"{name.upper()}_N")
        self.p = getattr(self.lib, f"{name.upper()}_P")
        self.nx = 2 * self.n + self.p
        self.nw = self.n + self.p

    def _in(self, a):
        arr = np.ascontiguousarray(a, dtype=self.dtype)
        return arr, self.ffi.cast(self.ctype, self.ffi.from_buffer(arr))

    def _call(self, kernel, shape, *inputs):
        return self._call_many(kernel, (shape,), *inputs)[0]

    def mass_matrix(self, q, theta):
        return self._call("mass_matrix", (self.n, self.n), q, theta)

    def coriolis_matrix(self, q, qd, theta):
        return self._call("coriolis_matrix", (self.n, self.n), q, qd, theta)

    def gravity(self, q, theta):
        return self._call("gravity", (self.n,), q, theta)

    def bias(self, q, qd, theta):
        return self._call("bias", (self.n,), q, qd, theta)

    def regressor(self, q, qd, v, a):
        return self._call("regressor", (self.n, self.p), q, qd, v, a)

    def regressor_offset(self, q, qd, v, a):
        return self._call("regressor_offset", (self.n,), q, qd, v, a)

    def inverse_dynamics(self, q, qd, qdd):
        """M qdd + C qd + G (+ friction) at the spec's true parameters (folded into the C)."""
        return self._call("inverse_dynamics", (self.n,), q, qd, qdd)

    def ekf_f(self, x, tau):
        return self._call("ekf_f", (self.nx,), x, tau)

    def ekf_jacobian(self, x, tau):
        return self._call("ekf_jacobian", (self.nx, self.nx), x, tau)

    def ekf_noise_input(self, x):
        return self._call("ekf_noise_input", (self.nx, self.nw), x)

    def regressor_products(self, q, qd, v, a, theta, w):
        """(Y theta + tau0, Y^T w) of Y = Y(q, qd, v, a), without forming Y."""
        return self._call_many("regressor_products", ((self.n,), (self.p,)),
                               q, qd, v, a, theta, w)

    def regressor_transpose(self, q, qd, v, a, w):
        """Y(q, qd, v, a)^T w, without forming Y."""
        return self._call("regressor_transpose", (self.p,), q, qd, v, a, w)

    def products_dynamics(self, q, qd, v, a, theta, w, qd_model):
        """(Y theta + tau0, Y^T w, M(q, theta), bias(q, qd_model, theta)) of one kernel."""
        n = self.n
        return self._call_many("products_dynamics", ((n,), (self.p,), (n, n), (n,)),
                               q, qd, v, a, theta, w, qd_model)

    def regressor_transpose_minv(self, q, qd, a, theta, w):
        """Y(q, qd, qd, a)^T M(q, theta)^-1 w (NaN if M is not positive definite)."""
        return self._call("regressor_transpose_minv", (self.p,), q, qd, a, theta, w)

    def model_torque(self, q, qd, a, theta):
        """M a + C qd + G (+ friction) at theta."""
        return self._call("model_torque", (self.n,), q, qd, a, theta)

    def ekf_model(self, x, tau):
        """(qdd, Fa, M^-1) from the EKF step's kernel: f = [qd, qdd, 0], Fa = d qdd / dx are
        the rows n..2n-1 of F (n x nx), M^-1 the non-constant block of Gw."""
        return self._call_many("ekf_model", ((self.n,), (self.n, self.nx), (self.n, self.n)),
                               x, tau)

    def _call_many(self, kernel, shapes, *inputs):
        """Call a kernel on the inputs; one new array per output shape, as float64."""
        outs = [np.zeros(s, dtype=self.dtype) for s in shapes]
        keep = [self._in(a) for a in inputs]
        getattr(self.lib, f"{self.name}_{kernel}")(
            *(ptr for _, ptr in keep), *(self.ffi.cast(self.ctype, self.ffi.from_buffer(o))
                                        for o in outs))
        return tuple(o.astype(np.float64) for o in outs)


# --- controllers ---------------------------------------------------------------------------


def _c_config(ffi, name, controller, Ts, torque_limit):
    """The C init struct of a reference controller instance (same gains, bounds, theta0)."""
    kind = {"lee-khalil": "lk", "craig": "craig", "ekf": "ekf"}.get(controller.name)
    if kind is None:
        raise ValueError(f"no C implementation of controller {controller.name!r}")
    if not controller.guarded:
        raise ValueError("the C core implements the output-feedback controllers only "
                         "(full_state baselines run in Python)")
    cfg = ffi.new(f"{name}_{kind}_config *")
    n = controller.n
    limit = np.zeros(n) if torque_limit is None else np.asarray(torque_limit, float)
    fields = {"torque_limit": limit, "theta0": controller.theta0, "Ts": Ts,
              "y_min": controller.y_min, "y_max": controller.y_max, "y_jump": controller.y_jump,
              "y_stuck": controller.y_stuck,
              "reinit_after": controller.reinit_after, "integrator": controller.integrator,
              "lower": controller.lower, "upper": controller.upper}
    if kind == "lk":
        fields.update(gamma=controller.gamma, kp=controller.kp, kv=controller.kv,
                      L1=controller.L1, L2=controller.L2, saturation=controller.sat,
                      lambda0=controller.cfg.lambda0, epsilon=controller.cfg.epsilon,
                      delta=controller.cfg.delta, saturation_hold=controller.saturation_hold)
    elif kind == "craig":
        fields.update(gamma=controller.gamma, kp=controller.kp, kv=controller.kv,
                      psi=controller.psi, K1=controller.K1, K2=controller.K2,
                      delta=controller.cfg.delta,
                      position_measured=int(controller.cfg.position == "measured"),
                      saturation_hold=controller.saturation_hold)
    else:
        q = np.diag(controller.Q)
        fields.update(kp=controller.kp, kv=controller.kv, R=controller.R, Q1=q[:n],
                      Q2=q[n:], P0=np.diag(controller.P0), gate_chi2=controller.cfg.gate_chi2,
                      pd_check_every=controller.cfg.pd_check_every)
    for key, value in fields.items():
        if key in INTEGER_FIELDS:
            setattr(cfg, key, int(value))
        elif np.ndim(value) == 0:
            setattr(cfg, key, float(value))
        else:
            getattr(cfg, key)[0:len(value)] = [float(v) for v in value]
    return kind, cfg


def generated_for(model, looped_forms: dict | None = None) -> Path:
    """The folder holding `generated/<name>/` for the model's spec: the checkout's when its
    model.json carries the same spec hash, else a build cached under the native cache keyed by
    the spec hash and the generator's sources (so the C backend runs any spec, wherever it
    lives, and a changed generator never reuses stale code). looped_forms (kernel -> bool):
    a build with those kernels' forms forced (modelgen.looped), keyed by them too."""
    import json

    import modelgen
    from modelgen.emit import render
    from modelgen.version import source_digest

    bundled = GENERATED / model.name / "model.json"
    if looped_forms is None and bundled.is_file() \
            and json.loads(bundled.read_text()).get("spec_sha256") == model.spec_sha256:
        return GENERATED
    key = model.spec_sha256 + source_digest()
    if looped_forms is not None:
        key += json.dumps(sorted(looped_forms.items()))
    out = cache_dir() / "specs" / hashlib.sha256(key.encode()).hexdigest()[:16]
    if not (out / model.name / "model.json").is_file():
        out.mkdir(parents=True, exist_ok=True)
        modelgen.build(model.spec, out, files=render(model.spec, looped_forms=looped_forms))
    return out


class NativeController:
    """A reference controller's C twin: same config, same `reset`/`step` interface, the state
    `z` (same layout as the reference) read from the C struct."""

    def __init__(self, model, controller, Ts, real="double", extra_cflags: tuple = (),
                 generated: Path | None = None):
        """generated: the folder holding generated/<name>/ to build (default: the bundled
        code for the spec, else a cached build of it)."""
        self.model, self.ref_ctrl, self.Ts, self.real = model, controller, Ts, real
        self.name = controller.name
        self.n = model.n
        self.ffi, self.lib = load_model_lib(model.name, real,
                                            generated=generated or generated_for(model),
                                            extra_cflags=tuple(extra_cflags))
        self.kind, self.cfg = _c_config(self.ffi, model.name, controller, Ts, model.torque_limit)
        self.c = self.ffi.new(f"{model.name}_{self.kind} *")
        self.dtype = np.float64 if real == "double" else np.float32
        status = self._fn("init")(self.c, self.cfg)
        if status != 0:
            raise ValueError(f"{model.name}_{self.kind}_init rejected the configuration "
                             f"(status {status})")

    def _fn(self, what):
        return getattr(self.lib, f"{self.model.name}_{self.kind}_{what}")

    def _ptr(self, arr):
        return self.ffi.cast(f"{self.model.name}_real *", self.ffi.from_buffer(arr))

    def _arr(self, v):
        return np.ascontiguousarray(v, dtype=self.dtype)

    @property
    def z(self):
        return np.frombuffer(self.ffi.buffer(self.c.z), dtype=self.dtype).astype(float)

    def estimates(self, z):
        return self.ref_ctrl.estimates(z)

    def reset(self, y0=None, ref0=None):
        y = self._arr(np.zeros(self.n) if y0 is None else y0)
        if self.kind == "lk":
            qd0 = self._arr(np.zeros(self.n) if ref0 is None else ref0.q)
            return self._fn("reset")(self.c, self._ptr(y), self._ptr(qd0))
        return self._fn("reset")(self.c, self._ptr(y))

    @property
    def counters(self) -> dict:
        """steps, errors, outliers, recoveries (and the EKF's cov_events) of the C struct."""
        out = {"steps": int(self.c.steps), "errors": int(self.c.errors),
               "outliers": int(self.c.guard.outliers),
               "recoveries": int(self.c.guard.recoveries)}
        if self.kind == "ekf":
            out["cov_events"] = int(self.c.cov_events)
        return out

    def step(self, meas, ref, Ts=None):
        """One sample: returns the torque (the status is in `last_status`)."""
        if Ts is not None and Ts != self.Ts:
            raise ValueError(f"this C controller was initialised for Ts = {self.Ts}, got {Ts}")
        bufs = [self._arr(v) for v in (meas.q, ref.q, ref.qd, ref.qdd)]
        tau = np.zeros(self.n, dtype=self.dtype)
        self.last_status = self._fn("step")(self.c, *(self._ptr(b) for b in bufs), self._ptr(tau))
        return tau.astype(float)

    def simulate(self, theta_plant, ref, noise, lsb, q0, steps, substeps, divergence,
                 log_state=True, fault=None, hold=None, z_every=1, theta_switch=None):
        """The whole sampled closed loop in C; returns (completed, q, qd, tau, z, status) logs
        (z: every z_every-th sample, empty unless log_state) and sets `last_diverged`. fault
        (added to y) and hold (1: y repeats the previous sample) are steps x n sensor-fault
        arrays (pyadapt.studies.faults). theta_switch: None or (k, theta_after), the plant's parameters
        from sample k on (a payload, pyadapt.sim.payload)."""
        n = self.n
        nz = len(self.c.z)
        z_every = max(1, int(z_every))
        logs = [np.zeros((steps, n), self.dtype) for _ in range(3)]
        log_z = np.zeros(((steps + z_every - 1) // z_every if log_state else 0, nz), self.dtype)
        log_status = np.zeros(steps, dtype=np.intc)
        opt = [None if a is None else self._arr(a) for a in (noise, fault)]
        hold_arr = None if hold is None else np.ascontiguousarray(hold, dtype=np.uint8)
        args = [self._arr(theta_plant), self._arr(ref)]
        q0 = self._arr(q0)
        null = self.ffi.NULL
        switch, after = (steps, None) if theta_switch is None else \
            (int(theta_switch[0]), self._arr(theta_switch[1]))
        ret = self._fn("simulate")(
            self.c, steps, substeps, self._ptr(args[0]),
            null if after is None else self._ptr(after), switch, self._ptr(args[1]),
            null if opt[0] is None else self._ptr(opt[0]), float(lsb),
            null if opt[1] is None else self._ptr(opt[1]),
            null if hold_arr is None else self.ffi.cast("unsigned char *",
                                                        self.ffi.from_buffer(hold_arr)),
            self._ptr(q0), float(divergence), *(self._ptr(a) for a in logs), z_every,
            self._ptr(log_z) if log_state else null,
            self.ffi.cast("int *", self.ffi.from_buffer(log_status)))
        done, self.last_diverged = abs(ret), ret < 0 or abs(ret) < steps
        zdone = (done + z_every - 1) // z_every
        return (done, *(a[:done].astype(float) for a in logs),
                log_z[:zdone].astype(float, copy=False), log_status[:done].astype(int))

    def bench(self, y, ref):
        """Time every step over recorded inputs (y: steps x n, ref: steps x 3n); returns ns."""
        y, ref = self._arr(y), self._arr(ref)
        ns = np.zeros(len(y), dtype=np.int64)
        done = self._fn("bench")(self.c, len(y), self._ptr(y), self._ptr(ref),
                                 self.ffi.cast("long long *", self.ffi.from_buffer(ns)))
        return ns[:done]

    def timer_overhead(self, n=100000):
        ns = np.zeros(n, dtype=np.int64)
        self.lib.pa_timer_overhead_ns(n, self.ffi.cast("long long *", self.ffi.from_buffer(ns)))
        return ns
