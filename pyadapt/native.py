"""cffi (API mode) bindings to the generated C of a robot.

`load_model_lib(name, real="double")` compiles `generated/<name>/*.c` with `csrc/` into a
Python extension on first use and caches it under `build/native/` (or `$PYADAPT_CACHE`),
keyed by a hash of the sources, the real type and the compiler flags. The extension exposes
the model kernels of DESIGN section 3; `ModelKernels` wraps them with numpy arrays.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import sys
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
GENERATED = REPO_ROOT / "generated"
CSRC = REPO_ROOT / "csrc"
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wdouble-promotion", "-Wfloat-equal"]

_PROTOTYPE = re.compile(r"^(?:void|int) [a-z0-9_]+\(.*\);$")
_DEFINE = re.compile(r"^#define ([A-Z0-9_]+) (\d+)\b")


def cache_dir() -> Path:
    return Path(os.environ.get("PYADAPT_CACHE", REPO_ROOT / "build" / "native"))


def _cdef(name: str, real: str, headers: list[Path]) -> str:
    lines = [f"typedef {real} {name}_real;"]
    for header in headers:
        text = header.read_text()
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
    digest.update(f"{real} {CFLAGS} {extra_cflags} {cffi.__version__} {sys.version}".encode())
    modname = f"_pyadapt_{name}_{real}_{digest.hexdigest()[:16]}"
    out = cache_dir()
    out.mkdir(parents=True, exist_ok=True)
    existing = list(out.glob(f"{modname}.*.so")) + list(out.glob(f"{modname}.so"))
    if not existing:
        ffi = cffi.FFI()
        ffi.cdef(_cdef(name, real, headers))
        macros = [(f"{name.upper()}_REAL_FLOAT", None)] if real == "float" else []
        includes = "\n".join(f'#include "{h.name}"' for h in headers)
        ffi.set_source(modname, includes, sources=[str(s) for s in sources],
                       include_dirs=[str(gen), str(CSRC)], define_macros=macros,
                       extra_compile_args=CFLAGS + list(extra_cflags), libraries=["m"])
        ffi.compile(tmpdir=str(out / f"tmp_{modname}"), verbose=False)
        existing = list(out.glob(f"tmp_{modname}/{modname}*.so"))
        final = out / existing[0].name
        os.replace(existing[0], final)
        existing = [final]
    spec = importlib.util.spec_from_file_location(modname, existing[0])
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.ffi, module.lib


class ModelKernels:
    """numpy wrapper of a robot's generated model kernels (same call shapes as RobotModel)."""

    def __init__(self, name: str, real: str = "double"):
        self.name = name
        self.ffi, self.lib = load_model_lib(name, real)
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
        keep, ptrs = [], []
        for a in inputs:
            arr, ptr = self._in(a)
            keep.append(arr)
            ptrs.append(ptr)
        out = np.zeros(shape, dtype=self.dtype)
        getattr(self.lib, f"{self.name}_{kernel}")(*ptrs, self.ffi.cast(
            self.ctype, self.ffi.from_buffer(out)))
        return out.astype(np.float64)

    def mass_matrix(self, q, theta):
        return self._call("mass_matrix", (self.n, self.n), q, theta)

    def coriolis_matrix(self, q, qd, theta):
        return self._call("coriolis_matrix", (self.n, self.n), q, qd, theta)

    def gravity(self, q, theta):
        return self._call("gravity", (self.n,), q, theta)

    def regressor(self, q, qd, v, a):
        return self._call("regressor", (self.n, self.p), q, qd, v, a)

    def ekf_f(self, x, tau):
        return self._call("ekf_f", (self.nx,), x, tau)

    def ekf_jacobian(self, x, tau):
        return self._call("ekf_jacobian", (self.nx, self.nx), x, tau)

    def ekf_noise_input(self, x):
        return self._call("ekf_noise_input", (self.nx, self.nw), x)
