"""C99 emission of the model kernels and `model.json`.

`build(spec, outdir)` writes `generated/<name>/` atomically: files are produced in a temporary
folder next to the target and moved into place only when complete. Output is deterministic:
no timestamps, sorted keys, and SymPy's canonical CSE ordering.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import casadi as cs
import sympy as sp

from .version import __version__
from .atomic import atomic_dir
from .casadi_c import CasadiBlock, sx_key
from .cprint import CPrinter, LiteralRangeError
from .emit_control import control_header, control_source
from .emit_defaults import defaults_header, defaults_source
from .gains import model_based_gains
from . import looped
from .physical import layout as physical_layout
from .emit_build import cmake_lists, makefile
from .derivation import Derivation, derive
from .errors import SpecError
from .specs import Spec
from .untrusted import comment_text, file_label


def ldlt_ops(n: int) -> int:
    """Flops of pa_ldlt (csrc/pa_linalg.h) for an n x n matrix."""
    return sum(2 * j + 1 + (n - 1 - j) * (2 * j + 1) for j in range(n))


def ldlt_solve_ops(n: int, m: int) -> int:
    """Flops of pa_ldlt_solve for m right-hand sides."""
    return (2 * n * n - n) * m


@dataclass(frozen=True)
class Kernel:
    """One model kernel: `void <name>_<kernel>(const real <inputs>[]..., real <outputs>[]...)`.
    `doc` holds the comment lines written above its prototype in `<name>_model.h`."""
    name: str
    inputs: tuple
    outputs: tuple
    doc: tuple = ()


# (No argument may be named like the work array of the CasADi printer, `w`: it would shadow
# it. tests/modelgen/test_emit.py checks.)
# Array sizes by argument name, in the header's macros (N joints, P parameters, NX = 2N + P,
# NW = N + P); matrices are row-major.
ARRAY_SHAPES = {"q": ("N",), "qd": ("N",), "v": ("N",), "a": ("N",), "qdd": ("N",),
                "tau": ("N",), "theta": ("P",), "x": ("NX",), "M": ("N", "N"), "C": ("N", "N"),
                "g": ("N",), "h": ("N",), "Y": ("N", "P"), "tau0": ("N",), "f": ("NX",),
                "F": ("NX", "NX"), "Gw": ("NX", "NW"), "Fa": ("N", "NX"), "Minv": ("N", "N"),
                "weights": ("N",), "phi": ("P",), "qd_model": ("N",)}

# The one list of model kernels: definitions (ModelEmitter.source, in this order), prototypes
# (ModelEmitter.header), model.json's "kernels" (and through it the benchmark harness) and the
# cffi declarations (read from the header).
KERNELS = (
    Kernel("mass_matrix", ("q", "theta"), ("M",)),
    Kernel("coriolis_matrix", ("q", "qd", "theta"), ("C",),
           ("/* Christoffel form: Mdot - 2C is skew-symmetric */",)),
    Kernel("gravity", ("q", "theta"), ("g",)),
    Kernel("bias", ("q", "qd", "theta"), ("h",),
           ("/* h = C(q, qd) qd + G(q) + friction(qd): with M, the model torque of every law */",)),
    Kernel("regressor", ("q", "qd", "v", "a"), ("Y",),
           ("/* Slotine-Li regressor: Y*theta = M(q) a + C(q, qd) v + G(q); Y is N x P */",)),
    Kernel("regressor_offset", ("q", "qd", "v", "a"), ("tau0",),
           ("/* tau0 = M a + C v + G - Y theta: the share of link quantities that are numbers in a",
            " * `parameters = [list]` spec (identically zero otherwise) */")),
    Kernel("regressor_products", ("q", "qd", "v", "a", "theta", "weights"), ("tau", "phi"),
           ("/* The adaptive laws' two products of the regressor, without forming it:",
            " * tau = Y(q, qd, v, a) theta + tau0 = M a + C(q, qd) v + G (+ friction)",
            " * and phi = Y^T weights (P) */")),
    Kernel("regressor_transpose", ("q", "qd", "v", "a", "weights"), ("phi",),
           ("/* phi = Y(q, qd, v, a)^T weights (P), without forming Y */",)),
    Kernel("products_dynamics", ("q", "qd", "v", "a", "theta", "weights", "qd_model"),
           ("tau", "phi", "M", "h"),
           ("/* Lee-Khalil's law and its observer's model at one q in one kernel (sin/cos and the",
            " * kinematics computed once): regressor_products' tau and phi, M(q, theta) and",
            " * h = bias(q, qd_model, theta) */")),
    Kernel("regressor_transpose_minv", ("q", "qd", "a", "theta", "weights"), ("phi",),
           ("/* phi = Y(q, qd, qd, a)^T M(q, theta)^-1 weights (Craig's Eq. 15) with one shared",
            " * evaluation at q; all NaN if M is not positive definite there */",)),
    Kernel("model_torque", ("q", "qd", "a", "theta"), ("tau",),
           ("/* tau = M(q) a + C(q, qd) qd + G(q) + friction(qd) at theta: the computed",
            " * torque of Eq. (13) */")),
    Kernel("inverse_dynamics", ("q", "qd", "qdd"), ("tau",),
           ("/* Inverse dynamics at the spec's true parameters (numbers folded into the code) */",)),
    Kernel("ekf_f", ("x", "tau"), ("f",),
           ("/* EKF model on x = [q, qd, theta] (Eqs. 18-21): f, F = df/dx (NX x NX) and the noise",
            " * input matrix Gw (NX x NW). M is factorised (LDL^T); if it is not positive",
            " * definite at x, every output element is NaN. */")),
    Kernel("ekf_jacobian", ("x", "tau"), ("F",)),
    Kernel("ekf_noise_input", ("x",), ("Gw",)),
    Kernel("ekf_model", ("x", "tau"), ("qdd", "Fa", "Minv"),
           ("/* The EKF step's kernel: the blocks of f, F and Gw that depend on x, with one",
            " * factorisation and no constant entries written: qdd (f = [qd, qdd, 0]), Fa = d qdd / dx",
            " * (N x NX: F = [[0, I, 0], [Fa], [0, 0, 0]]) and M^-1 (Gw = [[0, 0], [M^-1, 0], [0, I]]);",
            " * all NaN if M is not positive definite at x. */")),
)
KERNEL = {k.name: k for k in KERNELS}


def signature(kernel: Kernel, real: str) -> str:
    return ", ".join([f"const {real} {a}[]" for a in kernel.inputs]
                     + [f"{real} {a}[]" for a in kernel.outputs])


def kernels_json(n: int, p: int) -> list:
    """model.json's "kernels": name, and each argument with its shape in numbers."""
    size = {"N": n, "P": p, "NX": 2 * n + p, "NW": n + p}
    arg = lambda a: {"name": a, "shape": [size[d] for d in ARRAY_SHAPES[a]]}  # noqa: E731
    return [{"name": k.name, "inputs": [arg(a) for a in k.inputs],
             "outputs": [arg(a) for a in k.outputs]} for k in KERNELS]


class Block:
    """A CSE'd group of scalar assignments `target = expr`, split into an early part and a late
    part: temporaries that depend on `late_symbols` (values computed in between, such as the
    accelerations from the LDL^T solve) are emitted after them."""

    def __init__(self, printer: CPrinter, real: str, early: list, late: list = (),
                 late_symbols=()):
        self.printer = printer
        self.real = real
        targets = [t for t, _ in early] + [t for t, _ in late]
        exprs = [e for _, e in early] + [e for _, e in late]
        tmp = sp.numbered_symbols("t", real=True)
        replacements, reduced = sp.cse(exprs, symbols=tmp, order="canonical")
        late_set = set(late_symbols)
        self.early_lines, self.late_lines = [], []
        for sym, expr in replacements:
            deps = expr.free_symbols
            if deps & late_set:
                late_set.add(sym)
                dest = self.late_lines
            else:
                dest = self.early_lines
            printer.symbol_map[sym] = str(sym)
            dest.append(f"    const {real} {sym} = {printer(expr)};")
        for k, (target, expr) in enumerate(zip(targets, reduced)):
            line = f"    {target} = {printer(expr)};"
            (self.early_lines if k < len(early) else self.late_lines).append(line)


def _key(s):
    """Printer symbol-map key: SymPy symbols themselves, CasADi SX symbols by name."""
    return s if isinstance(s, sp.Basic) else sx_key(s)


def _arg_map(groups: dict) -> dict:
    """Symbol -> C text for the given {C array name: symbol tuple} inputs."""
    out = {}
    for array, (symbols, offset) in groups.items():
        for i, s in enumerate(symbols):
            out[_key(s)] = f"{array}[{offset + i}]"
    return out


def _unused(used_arrays: set, args: list) -> list:
    return [f"    (void){a};" for a in args if a not in used_arrays]


def _used_arrays(lines: list, args: list) -> set:
    text = "\n".join(lines)
    return {a for a in args if f"{a}[" in text}


class ModelEmitter:
    def __init__(self, deriv: Derivation, looped_forms: dict | None = None):
        self.d = deriv
        self.name = deriv.spec.name
        self.NAME = self.name.upper()
        self.real = f"{self.name}_real"
        self.ops = {}
        self.forms = {}   # kernel -> the form chosen by operation count (model.json "forms")
        self.looped_forms = looped_forms   # kernel -> bool: force the looped form (or not)
        self.chain_maps = None    # (C text of the chain's table and maps, their ops), once made
        self.chain_used = False   # a kernel took the looped form: the chain goes into the file

    # --- helpers -------------------------------------------------------------------------
    def _block(self, pr, early, late=(), late_symbols=()):
        cls = CasadiBlock if self.d.backend == "casadi" else Block
        return cls(pr, self.real, early, late, late_symbols=late_symbols)

    def _printer(self, groups):
        return CPrinter(self.name, _arg_map(groups))

    def _function(self, kernel, body_lines, extra_ops=0, ops=0, reads_all=False):
        """The C definition of a KERNELS entry (inputs that the body never reads are cast to
        void; reads_all: the body passes every input on)."""
        k = KERNEL[kernel]
        used = set(k.inputs) if reads_all else _used_arrays(body_lines, list(k.inputs))
        self.ops[kernel] = ops + extra_ops
        lines = [f"void {self.name}_{kernel}({signature(k, self.real)})", "{"]
        lines += _unused(used, list(k.inputs))
        lines += body_lines
        lines.append("}")
        return "\n".join(lines)

    def _x_printer(self, extra=None):
        d, n = self.d, self.d.n
        sm = {}
        for i, s in enumerate(d.q):
            sm[_key(s)] = f"x[{i}]"
        for i, s in enumerate(d.qd):
            sm[_key(s)] = f"x[{n + i}]"
        for i, s in enumerate(d.theta):
            sm[_key(s)] = f"x[{2 * n + i}]"
        for i, s in enumerate(d.tau):
            sm[_key(s)] = f"tau[{i}]"
        sm.update(extra or {})
        return CPrinter(self.name, sm)

    def _matrix_assignments(self, array, mat, triangle=None):
        """Assignments array[i*cols+j] = mat[i, j]; `triangle` = "upper" or "lower" keeps one
        triangle of a symmetric matrix (pa_ldlt reads the lower one)."""
        rows, cols = mat.shape
        out = []
        for i in range(rows):
            for j in range(cols):
                if (triangle == "upper" and j < i) or (triangle == "lower" and j > i):
                    continue
                out.append((f"{array}[{i * cols + j}]", mat[i, j]))
        return out

    def _symmetric_copy(self, array, n):
        return [f"    {array}[{j * n + i}] = {array}[{i * n + j}];"
                for i in range(n) for j in range(i + 1, n)]

    # --- kernels -------------------------------------------------------------------------
    def mass_matrix(self):
        d = self.d
        pr = self._printer({"q": (d.q, 0), "theta": (d.theta, 0)})
        b = self._block(pr, self._matrix_assignments("M", d.M, triangle="upper"))
        body = b.early_lines + self._symmetric_copy("M", d.n)
        return self._function("mass_matrix", body, ops=pr.ops)

    def coriolis_matrix(self):
        """C(q, qd) in the Christoffel form (modelgen.derivation.christoffel): the paper's Eq. (6)
        for the Carleton robot."""
        d = self.d
        pr = self._printer({"q": (d.q, 0), "qd": (d.qd, 0), "theta": (d.theta, 0)})
        b = self._block(pr, self._matrix_assignments("C", d.C))
        return self._function("coriolis_matrix", b.early_lines, ops=pr.ops)

    def gravity(self):
        d = self.d
        pr = self._printer({"q": (d.q, 0), "theta": (d.theta, 0)})
        b = self._block(pr, self._matrix_assignments("g", d.G))
        return self._function("gravity", b.early_lines, ops=pr.ops)

    def bias(self):
        """h = C(q, qd) qd + G(q) (+ friction): every torque of Eq. (1) but M qdd."""
        d = self.d
        pr = self._printer({"q": (d.q, 0), "qd": (d.qd, 0), "theta": (d.theta, 0)})
        b = self._block(pr, self._matrix_assignments("h", d.bias))
        return self._function("bias", b.early_lines, ops=pr.ops)

    def regressor(self):
        d = self.d
        pr = self._printer({"q": (d.q, 0), "qd": (d.qd, 0), "v": (d.v, 0), "a": (d.a, 0)})
        b = self._block(pr, self._matrix_assignments("Y", d.Y))
        return self._function("regressor", b.early_lines, ops=pr.ops)

    def ekf_f(self):
        d, r, N = self.d, self.real, self.NAME
        n = d.n
        pr = self._x_printer()
        h = d.bias
        early = self._matrix_assignments("L", d.M, triangle="lower")
        early += [(f"qdd[{i}]", d.tau[i] - h[i]) for i in range(n)]
        b = self._block(pr, early)
        body = [f"    {r} L[{N}_N * {N}_N];", f"    {r} qdd[{N}_N];"]
        body += b.early_lines
        body += [
            "    /* Eq. (19): qdd = M^-1 (tau - C qd - G); csrc/pa_model.h */",
            f"    if (pa_model_solve({N}_N, L, qdd) != 0) {{",
            f"        pa_model_nan(f, {N}_NX);",
            "        return;",
            "    }",
            f"    pa_model_f({N}_N, {N}_NX, x, qdd, f);",
        ]
        return self._function("ekf_f", body,
                              ops=pr.ops, extra_ops=ldlt_ops(n) + ldlt_solve_ops(n, 1))

    def regressor_offset(self):
        """tau0 with Y theta + tau0 = M a + C v + G (+ friction): the torque of the link
        quantities that are numbers (a `parameters = [list]` spec); zero otherwise."""
        d = self.d
        pr = self._printer({"q": (d.q, 0), "qd": (d.qd, 0), "v": (d.v, 0), "a": (d.a, 0)})
        b = self._block(pr, self._matrix_assignments("tau0", d.Y0))
        return self._function("regressor_offset", b.early_lines, ops=pr.ops)

    def _cheapest(self, kernel, groups, forms, late=None, late_symbols=(), extra_ops=0):
        """(printer, block) of the form with the fewest operations, forms = {name: assignments}
        (with `late` = {name: late assignments}, after `late_symbols` are known); the choice
        and every form's count (plus `extra_ops`, the hand-written solve's) go to model.json's
        "forms"."""
        best, counts = None, {}
        for form, assignments in forms.items():
            pr = self._printer(groups)
            b = self._block(pr, assignments, late[form] if late else (), late_symbols)
            counts[form] = pr.ops + extra_ops
            if best is None or pr.ops < best[1].ops:
                best = (form, pr, b)
        self.forms[kernel] = {"chosen": best[0], "ops": counts}
        return best[1], best[2]

    # --- the looped per-link form (modelgen/looped.py, csrc/pa_chain.h) ------------------
    def _takes_looped(self, kernel):
        """Whether `kernel` takes the looped form (by its cheapest straight-line count, or the
        override); model.json's "forms" records the looped form's count beside the others."""
        if kernel not in looped.LOOPED or not looped.has_chain(self.d):
            return False
        if self.chain_maps is None:
            self.chain_maps = self._chain_parameter_functions()
        entry = self.forms[kernel]
        straight = entry["ops"][entry["chosen"]]
        entry["ops"]["looped"] = looped.loop_ops(kernel, self.d.spec.chain) + self.chain_maps[1]
        if not looped.choose(kernel, straight, self.looped_forms):
            return False
        entry["chosen"] = "looped"
        self.chain_used = True
        return True

    def _chain_parameter_functions(self):
        """(C text, ops): the chain's table, <name>_chain_parameters (theta -> per link the ten
        joint-frame parameters and the extras ia, fv, fc) and its transpose (d(gpi^T pi +
        gex^T ex)/d theta: the link products of Y^T w mapped to theta); ops of both maps."""
        d, r, nm = self.d, self.real, self.name
        pi, ex = looped.link_parameter_exprs(d)
        pr = self._printer({"theta": (d.theta, 0)})
        b = self._block(pr, [(f"pi[{k}]", e) for k, e in enumerate(pi)]
                        + [(f"ex[{k}]", e) for k, e in enumerate(ex)])
        ops = pr.ops
        lines = [f"static void {nm}_chain_parameters(const {r} theta[], {r} pi[], {r} ex[])",
                 "{", *_unused(_used_arrays(b.early_lines, ["theta"]), ["theta"]),
                 *b.early_lines, "}", ""]
        gpi = tuple(cs.SX.sym(f"gpi.{k}") for k in range(len(pi)))
        gex = tuple(cs.SX.sym(f"gex.{k}") for k in range(len(ex)))
        phi = cs.gradient(cs.dot(cs.vertcat(*gpi, *gex), cs.vertcat(*pi, *ex)),
                          cs.vertcat(*d.theta))
        pr = self._printer({"gpi": (gpi, 0), "gex": (gex, 0)})
        b = self._block(pr, [(f"phi[{j}]", phi[j]) for j in range(d.p)])
        ops += pr.ops
        args = ["gpi", "gex"]
        lines += [f"static void {nm}_chain_parameters_transpose(const {r} gpi[], const {r} gex[],"
                  f" {r} phi[])", "{", *_unused(_used_arrays(b.early_lines, args), args),
                  *b.early_lines, "}"]
        return looped.chain_table(nm, self.NAME, d.spec.chain) + [""] + lines, ops

    def _coulomb(self, v):
        return f"pa_chain_coulomb({v}, {looped.literal(self.NAME, looped.coulomb_scale(self.d))})"

    def _looped_products_dynamics(self):
        """products_dynamics in the looped per-link form: the same outputs (csrc/pa_chain.h)."""
        nm, N, r = self.name, self.NAME, self.real
        return [
            "    pa_chain_frames fr;",
            "    pa_chain_motion mo;",
            f"    {r} pi[10 * {N}_N], ex[3 * {N}_N], gpi[10 * {N}_N], gex[3 * {N}_N];",
            "    int i;",
            f"    {nm}_chain_parameters(theta, pi, ex);",
            f"    pa_chain_kinematics({nm}_chain, q, &fr);",
            "    /* tau = M a + C(q, qd) v + G: one bilinear pass, its motion kept for Y^T w */",
            f"    pa_chain_pass({nm}_chain, &fr, pi, {nm}_chain_g0, qd, v, a, tau, &mo);",
            f"    pa_chain_products({nm}_chain, &fr, &mo, weights, gpi);",
            f"    pa_chain_mass({nm}_chain, &fr, pi, M);",
            f"    pa_chain_pass({nm}_chain, &fr, pi, {nm}_chain_g0, qd_model, qd_model, 0, h, 0);",
            f"    for (i = 0; i < {N}_N; ++i) {{   /* the joint extras: rotor inertia, friction */",
            f"        const {r} cq = {self._coulomb('qd[i]')};",
            f"        const {r} cm = {self._coulomb('qd_model[i]')};",
            "        tau[i] += ex[3 * i] * a[i] + ex[3 * i + 1] * qd[i] + ex[3 * i + 2] * cq;",
            "        h[i] += ex[3 * i + 1] * qd_model[i] + ex[3 * i + 2] * cm;",
            f"        M[i * {N}_N + i] += ex[3 * i];",
            "        gex[3 * i] = weights[i] * a[i];",
            "        gex[3 * i + 1] = weights[i] * qd[i];",
            "        gex[3 * i + 2] = weights[i] * cq;",
            "    }",
            f"    {nm}_chain_parameters_transpose(gpi, gex, phi);"]

    def _regressor_kernel(self, kernel, groups, outputs):
        """A kernel of the regressor's products, `outputs` = [(array, index into the form)]."""
        forms = {form: [x for array, k in outputs
                        for x in self._matrix_assignments(array, exprs[k])]
                 for form, exprs in self.d.regressor_forms().items()}
        pr, b = self._cheapest(kernel, groups, forms)
        return self._function(kernel, b.early_lines, ops=pr.ops)

    def regressor_products(self):
        """tau = Y theta + tau0 and phi = Y^T weights in one block (Lee-Khalil's law and its
        adaptation), in the cheapest of the derivation's forms: for serial robots from the
        regressor's torque graph, with Y^T w by reverse mode or by virtual power (modelgen.rnea),
        or from the dense Y."""
        d = self.d
        groups = {"q": (d.q, 0), "qd": (d.qd, 0), "v": (d.v, 0), "a": (d.a, 0),
                  "theta": (d.theta, 0), "weights": (d.w, 0)}
        return self._regressor_kernel("regressor_products", groups, [("tau", 0), ("phi", 1)])

    def regressor_transpose(self):
        """phi = Y^T weights alone (Craig's adaptation law needs no Y theta)."""
        d = self.d
        groups = {"q": (d.q, 0), "qd": (d.qd, 0), "v": (d.v, 0), "a": (d.a, 0),
                  "weights": (d.w, 0)}
        return self._regressor_kernel("regressor_transpose", groups, [("phi", 1)])

    def _substitute(self, expr, old, new):
        """expr with the symbols `old` replaced by `new` (either backend)."""
        if self.d.backend == "casadi":
            return cs.substitute(expr, cs.vertcat(*old), cs.vertcat(*new))
        return expr.xreplace(dict(zip(old, new)))

    def _fresh(self, prefix):
        """n new joint symbols (either backend), e.g. a second velocity argument, named
        `<prefix>.<i>`: no spec name has a dot (specs.common.SYMBOL_RE), so they cannot be a
        joint's or a parameter's symbol."""
        if self.d.backend == "casadi":
            return tuple(cs.SX.sym(f"{prefix}.{i}") for i in range(self.d.n))
        return tuple(sp.Symbol(f"{prefix}.{i}", real=True) for i in range(self.d.n))

    def products_dynamics(self):
        """regressor_products' two products and the model Lee-Khalil's observer integrates,
        M(q) and h(q, qd_model), in one block: the law and the forward dynamics of every RK4
        stage are at the same q (pyadapt's csrc/pa_lee_khalil.h), so their sin/cos and link
        kinematics are computed once. The regressor part takes the cheapest form, its Y theta
        optionally with M a from that M (the forms "<form>, M a")."""
        d = self.d
        qm = self._fresh("qd_model")
        groups = {"q": (d.q, 0), "qd": (d.qd, 0), "v": (d.v, 0), "a": (d.a, 0),
                  "theta": (d.theta, 0), "weights": (d.w, 0), "qd_model": (qm, 0)}
        dynamics = (self._matrix_assignments("M", d.M, triangle="upper")
                    + self._matrix_assignments("h", self._substitute(d.bias, d.qd, qm)))
        regressor = d.regressor_forms()
        forms = {form: self._matrix_assignments("tau", exprs[0])
                 + self._matrix_assignments("phi", exprs[1]) + dynamics
                 for form, exprs in regressor.items()}
        if hasattr(d, "products_torque"):   # serial robots: Y theta's M a from the M returned
            tau = self._matrix_assignments("tau", d.products_torque())
            forms.update({f"{form}, M a": tau + self._matrix_assignments("phi", exprs[1])
                          + dynamics for form, exprs in regressor.items() if form != "dense"})
        pr, b = self._cheapest("products_dynamics", groups, forms)
        if self._takes_looped("products_dynamics"):
            return self._function("products_dynamics", self._looped_products_dynamics(),
                                  ops=self.forms["products_dynamics"]["ops"]["looped"],
                                  reads_all=True)
        body = b.early_lines + self._symmetric_copy("M", d.n)
        return self._function("products_dynamics", body, ops=pr.ops)

    def regressor_transpose_minv(self):
        """Craig's adaptation product Y(q, qd, qd, a)^T M^-1 weights: M(q) into L (early), the
        solve, then Y^T at the solved weights (late) in the same common-subexpression graph,
        so the regressor reuses M's sin/cos and kinematics. The cheapest regressor form."""
        d, r, N = self.d, self.real, self.NAME
        n = d.n
        groups = {"q": (d.q, 0), "qd": (d.qd, 0), "a": (d.a, 0), "theta": (d.theta, 0),
                  "wm": (d.w, 0)}
        early = self._matrix_assignments("L", d.M, triangle="lower")
        extra = ldlt_ops(n) + ldlt_solve_ops(n, 1)
        forms = d.regressor_forms()
        late = {form: self._matrix_assignments("phi", self._substitute(exprs[1], d.v, d.qd))
                for form, exprs in forms.items()}
        pr, b = self._cheapest("regressor_transpose_minv", groups, dict.fromkeys(forms, early),
                               late, late_symbols=d.w, extra_ops=extra)
        body = [f"    {r} L[{N}_N * {N}_N];", f"    {r} wm[{N}_N];"]
        body += b.early_lines
        body += [f"    wm[{i}] = weights[{i}];" for i in range(n)]
        body += [f"    if (pa_model_solve({N}_N, L, wm) != 0) {{   /* wm = M^-1 weights */",
                 f"        pa_model_nan(phi, {N}_P);",
                 "        return;", "    }"]
        body += b.late_lines
        return self._function("regressor_transpose_minv", body, ops=pr.ops, extra_ops=extra)

    def model_torque(self):
        """M a + C qd + G (+ friction) at theta, in the cheaper form: for serial robots one
        RNEA pass, or M a + h."""
        d = self.d
        groups = {"q": (d.q, 0), "qd": (d.qd, 0), "a": (d.a, 0), "theta": (d.theta, 0)}
        forms = {form: self._matrix_assignments("tau", expr)
                 for form, expr in d.model_torque_forms().items()}
        pr, b = self._cheapest("model_torque", groups, forms)
        return self._function("model_torque", b.early_lines, ops=pr.ops)

    def inverse_dynamics(self):
        """Eq. (1): tau = M qdd + C qd + G (+ friction) at the spec's true parameters, numbers
        folded."""
        d = self.d
        pr = self._printer({"q": (d.q, 0), "qd": (d.qd, 0), "qdd": (d.a, 0)})
        b = self._block(pr, self._matrix_assignments("tau", d.inverse_dynamics))
        return self._function("inverse_dynamics", b.early_lines, ops=pr.ops)

    def _ekf_blocks(self, J_array, qdd_array):
        """(printer, block) of the EKF kernels: early = the lower triangle of M into L and
        `qdd_array` = tau - h; late (after qdd is solved for) = -[dr/dq, dr/dqd, Y] at
        a = qdd into `J_array` (N x NX, row-major), r = M a + C qd + G."""
        d = self.d
        n, nx = d.n, 2 * d.n + d.p
        pr = self._x_printer({_key(a): f"{qdd_array}[{i}]" for i, a in enumerate(d.a)})
        early = self._matrix_assignments("L", d.M, triangle="lower")
        early += [(f"{qdd_array}[{i}]", d.tau[i] - d.bias[i]) for i in range(n)]
        J = d.ekf_J
        late = [(f"{J_array}[{i * nx + j}]", -J[i, j]) for i in range(n) for j in range(nx)]
        return pr, self._block(pr, early, late, late_symbols=d.a)

    def ekf_jacobian(self):
        """F = df/dx, dense NX x NX (for users and tests; the EKF step calls ekf_model)."""
        d, r, N = self.d, self.real, self.NAME
        n, nx = d.n, 2 * d.n + d.p
        pr, b = self._ekf_blocks("J", "qdd")
        body = [f"    {r} L[{N}_N * {N}_N];", f"    {r} qdd[{N}_N];",
                f"    {r} J[{N}_N * {N}_NX];"]
        body += b.early_lines
        body += [f"    if (pa_model_solve({N}_N, L, qdd) != 0) {{",
                 f"        pa_model_nan(F, {N}_NX * {N}_NX);",
                 "        return;", "    }",
                 "    /* -[dr/dq, dr/dqd, Y(q, qd, qd, qdd)] with r = M qdd + C qd + G */"]
        body += b.late_lines
        body += [f"    pa_model_jacobian({N}_N, {N}_NX, L, J, F);"]
        extra = ldlt_ops(n) + ldlt_solve_ops(n, 1 + nx)
        return self._function("ekf_jacobian", body, ops=pr.ops, extra_ops=extra)

    def ekf_model(self):
        """The EKF step's kernel: only the blocks of f, F and Gw that are not constant, with one
        factorisation of M: qdd (f = [qd, qdd, 0]), Fa = d qdd / dx (the N dense rows of
        F = [[0, I, 0], [Fa], [0, 0, 0]]) and M^-1 (Gw = [[0, 0], [M^-1, 0], [0, I]]).
        Nothing else is written: no zero fill of F."""
        d, r, N = self.d, self.real, self.NAME
        n, nx = d.n, 2 * d.n + d.p
        pr, b = self._ekf_blocks("Fa", "acc")
        body = [f"    {r} L[{N}_N * {N}_N];", f"    {r} acc[{N}_N];"]
        body += b.early_lines
        body += [f"    if (pa_model_solve({N}_N, L, acc) != 0) {{   /* Eq. (19) */",
                 f"        pa_model_nan(qdd, {N}_N);",
                 f"        pa_model_nan(Fa, {N}_N * {N}_NX);",
                 f"        pa_model_nan(Minv, {N}_N * {N}_N);",
                 "        return;", "    }",
                 "    /* -[dr/dq, dr/dqd, Y(q, qd, qd, qdd)] with r = M qdd + C qd + G */"]
        body += b.late_lines
        body += [f"    pa_model_blocks({N}_N, {N}_NX, L, acc, qdd, Fa, Minv);"]
        extra = ldlt_ops(n) + ldlt_solve_ops(n, 1 + nx) + ldlt_solve_ops(n, n)
        return self._function("ekf_model", body, ops=pr.ops, extra_ops=extra)

    def ekf_noise_input(self):
        d, r, N = self.d, self.real, self.NAME
        n = d.n
        pr = self._x_printer()
        b = self._block(pr, self._matrix_assignments("L", d.M, triangle="lower"))
        body = [f"    {r} L[{N}_N * {N}_N];", f"    {r} Minv[{N}_N * {N}_N];"]
        body += b.early_lines
        body += [
            f"    if (pa_ldlt({N}_N, L) != 0) {{",
            f"        pa_model_nan(Gw, {N}_NX * {N}_NW);",
            "        return;",
            "    }",
            "    /* Eq. (21): Gw = [[0, 0], [M^-1, 0], [0, I]] */",
            f"    pa_model_noise_input({N}_N, {N}_NX, {N}_NW, L, Minv, Gw);",
        ]
        return self._function("ekf_noise_input", body,
                              ops=pr.ops,
                              extra_ops=ldlt_ops(n) + ldlt_solve_ops(n, n))

    # --- files ---------------------------------------------------------------------------
    def source(self):
        funcs = [getattr(self, k.name)() for k in KERNELS]
        N = self.NAME
        pre = [
            f'#include "{self.name}_model.h"',
            "#include <float.h>",
            "#include <math.h>",
            "",
            f"typedef {self.real} pa_real;",
            f"#define PA_SQRT(x) {N}_SQRT(x)",
            f"#ifdef {N}_REAL_FLOAT",
            "#define PA_REAL_HUGE FLT_MAX",
            "#else",
            "#define PA_REAL_HUGE DBL_MAX",
            "#endif",
            '#include "pa_model.h"   /* factorising, solving, assembly, NaN policy */',
            "",
        ]
        if self.chain_used:
            pre += self.chain_maps[0] + [""]
        # the kernels only (not pa_model.h, pa_chain.h or a unity build's next file)
        gcc = "#if defined(__GNUC__) && !defined(__clang__) && !defined(__INTEL_COMPILER)"
        pre += ["/* gcc's basic-block vectoriser pairs the kernels' scalar expressions at the cost",
                " * of shuffles: 17 % more instructions in the Panda's Coriolis matrix, no less",
                " * time */", gcc, "#pragma GCC push_options",
                '#pragma GCC optimize("no-tree-slp-vectorize")', "#endif", ""]
        post = ["", gcc, "#pragma GCC pop_options", "#endif"]
        return "\n".join(pre) + "\n" + "\n\n".join(funcs) + "\n" + "\n".join(post) + "\n"

    def header(self):
        d, N, r, nm = self.d, self.NAME, self.real, self.name
        s = self.d.spec
        lines = [
            f"#ifndef {N}_MODEL_H",
            f"#define {N}_MODEL_H",
            "",
            f"/* {comment_text(s.description)} */" if s.description else "",
            f"/* joints: {', '.join(s.joints)}; parameters theta: "
            f"{', '.join(p.name for p in s.parameters)} */",
            f"#define {N}_N {d.n}              /* joints */",
            f"#define {N}_P {d.p}              /* estimated parameters */",
            f"#define {N}_NX (2 * {N}_N + {N}_P)  /* EKF state x = [q, qd, theta] */",
            f"#define {N}_NW ({N}_N + {N}_P)      /* EKF noise w = [w1, w2] (Eq. 22) */",
            "",
            f"#ifdef {N}_REAL_FLOAT",
            f"typedef float {r};",
            f"#define {N}_R(x) x##f",
            f"#define {N}_SIN sinf",
            f"#define {N}_COS cosf",
            f"#define {N}_TAN tanf",
            f"#define {N}_TANH tanhf",
            f"#define {N}_EXP expf",
            f"#define {N}_LOG logf",
            f"#define {N}_SQRT sqrtf",
            f"#define {N}_POW powf",
            f"#define {N}_RINT rintf",
            "#else",
            f"typedef double {r};",
            f"#define {N}_R(x) x",
            f"#define {N}_SIN sin",
            f"#define {N}_COS cos",
            f"#define {N}_TAN tan",
            f"#define {N}_TANH tanh",
            f"#define {N}_EXP exp",
            f"#define {N}_LOG log",
            f"#define {N}_SQRT sqrt",
            f"#define {N}_POW pow",
            f"#define {N}_RINT rint",
            "#endif",
            "",
            "/* Matrices are row-major. */",
            *(line for k in KERNELS
              for line in (*k.doc, f"void {nm}_{k.name}({signature(k, r)});")),
            "",
            f"#endif /* {N}_MODEL_H */",
        ]
        return "\n".join(line for line in lines) + "\n"


def stamp(spec: Spec, ops: int, what: str) -> str:
    return (f"/* {what}\n"
            f" * generated by modelgen {__version__} from {file_label(spec.path.name)} — "
            "do not edit.\n"
            f" * spec sha256: {spec.sha256}\n"
            f" * operations: {ops}\n"
            f" */\n")


def model_json(spec: Spec, deriv: Derivation, ops: dict, forms: dict) -> str:
    data = {
        "name": spec.name,
        "description": spec.description,
        "generator": f"modelgen {__version__}",
        "spec_sha256": spec.sha256,
        "n": deriv.n,
        "p": deriv.p,
        "joints": list(spec.joints),
        "parameters": [{"name": p.name, "true": p.true, "initial": p.initial,
                        "bounds": list(p.bounds)} for p in spec.parameters],
        "torque_limit": list(spec.torque_limit) if spec.torque_limit else None,
        "ops": dict(ops),
        "forms": dict(forms),
        "kernels": kernels_json(deriv.n, deriv.p),
    }
    pset = spec.parameter_set
    if pset is not None:   # serial robots: theta in terms of the standard link quantities
        rank = {k: v for k, v in pset.rank.items() if "residual" not in k}  # machine-dependent
        data["parameter_set"] = {
            "mode": pset.mode, "extras": list(pset.extras),
            "standard_order": "m, mx, my, mz, ixx, ixy, iyy, ixz, iyz, izz (about the link "
                              "frame origin, in link-frame axes: DH frame i or the URDF "
                              "child link), then ia, fv, fc",
            "rank": rank or None,
            "map": pset.report(),
        }
        lay = physical_layout(pset)
        if lay is not None:
            data["parameter_set"]["physical"] = lay.to_json()
    return json.dumps(data, indent=2, sort_keys=False) + "\n"


def render(spec: Spec, deriv: Derivation | None = None, looped_forms: dict | None = None) -> dict:
    """All generated files for a spec, as {filename: text}; looped_forms (kernel -> bool)
    overrides the choice of the looped per-link form (modelgen/looped.py)."""
    deriv = deriv or derive(spec)
    em = ModelEmitter(deriv, looped_forms)
    try:
        source = em.source()
    except LiteralRangeError as exc:
        raise SpecError(spec.path, "model", f"a number derived from the spec's values does not "
                        f"fit the float build of the generated code: {exc}") from None
    header = em.header()
    total = sum(em.ops.values())
    gains = model_based_gains(spec, deriv)
    files = {
        f"{spec.name}_model.h": stamp(spec, total, f"{spec.name} model kernels (header)") + header,
        f"{spec.name}_model.c": stamp(spec, total, f"{spec.name} model kernels") + source,
        f"{spec.name}_control.h": stamp(spec, total, f"{spec.name} controller steps (header)")
        + control_header(spec),
        f"{spec.name}_control.c": stamp(spec, total, f"{spec.name} controller steps (glue for "
                                        "csrc/pa_control_impl.h)") + control_source(spec),
        f"{spec.name}_defaults.h": stamp(spec, total, f"{spec.name} default controller "
                                         "configurations (header)") + defaults_header(gains),
        f"{spec.name}_defaults.c": stamp(spec, total, f"{spec.name} default controller "
                                         "configurations") + defaults_source(gains, spec),
        "model.json": model_json(spec, deriv, em.ops, em.forms),
        "CMakeLists.txt": cmake_lists(spec),
        "Makefile": makefile(spec),
    }
    return files


def written_by_modelgen(folder: Path) -> bool:
    """Whether `folder` holds a modelgen output (its model.json names the generator)."""
    try:
        data = json.loads((Path(folder) / "model.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and str(data.get("generator", "")).startswith("modelgen ")


def build(spec: Spec, outdir, files: dict | None = None, force: bool = False) -> Path:
    """Write generated/<name>/ under `outdir` atomically (modelgen.atomic: the previous folder
    stays complete until replaced in one step); returns the robot's folder. An existing folder
    that modelgen did not write is only replaced with `force`."""
    files = files if files is not None else render(spec)

    def fill(tmp):
        for fname, text in files.items():
            (tmp / fname).write_text(text, encoding="utf-8", newline="\n")

    target = Path(outdir) / spec.name
    atomic_dir(target, fill, owned=written_by_modelgen, force=force,
               what="a folder modelgen did not write")
    return target
