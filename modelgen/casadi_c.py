"""C99 from CasADi SX graphs, in the same form as the SymPy printer's (cprint.py).

An SX expression list becomes a CasADi Function whose instruction sequence (after common-
subexpression elimination; CasADi's own register allocation of the work vector) is printed one
statement per instruction: literals as `<NAME>_R(...)`, functions as `<NAME>_SIN(...)` etc., so
the file compiles in double and float. Flops are counted per instruction (+ - * /, negation,
each math function as one), like the SymPy printer. Output is a pure function of the graph,
which CasADi builds deterministically, so re-running `modelgen build` is byte-identical.
"""
from __future__ import annotations

import casadi as cs

_BINARY = {cs.OP_ADD: "+", cs.OP_SUB: "-", cs.OP_MUL: "*", cs.OP_DIV: "/"}
_UNARY_FN = {cs.OP_SIN: "SIN", cs.OP_COS: "COS", cs.OP_TAN: "TAN", cs.OP_EXP: "EXP",
             cs.OP_LOG: "LOG", cs.OP_SQRT: "SQRT", cs.OP_TANH: "TANH"}


def sx_key(s) -> str:
    """Symbol-map key of an SX symbol (SX objects are not hashable)."""
    return s.name()


class CasadiBlock:
    """Assignments `target = expr` (SX scalars) printed as C; same interface as emit.Block:
    `early_lines`, `late_lines` (the late part is a separate scope evaluated after the values
    named by `late_symbols` are known)."""

    def __init__(self, printer, real: str, early: list, late: list = (), late_symbols=()):
        self.printer = printer
        self.real = real
        self.early_lines = self._lines(early, "w") if early else []
        self.late_lines = self._lines(list(late), "u") if late else []

    def _lines(self, assignments, wname):
        targets = [t for t, _ in assignments]
        exprs = cs.densify(cs.cse(cs.vertcat(*[cs.SX(e) for _, e in assignments])))
        symbols = cs.symvar(exprs)
        fn = cs.Function("k", symbols, [exprs], {"live_variables": True})
        pr = self.printer
        R, macro = self.real, pr.macro
        inputs = [pr.symbol_map[sx_key(s)] for s in symbols]
        body = []
        ops = 0
        def wv(k):
            return f"{wname}[{k}]"
        for k in range(fn.n_instructions()):
            op = fn.instruction_id(k)
            out = fn.instruction_output(k)
            arg = fn.instruction_input(k)
            if op == cs.OP_CONST:
                value = float(fn.instruction_constant(k))
                if value < 0:
                    text = f"(-{pr.literal(-value)})"
                else:
                    text = pr.literal(value)
                body.append(f"{wv(out[0])} = {text};")
            elif op == cs.OP_INPUT:
                body.append(f"{wv(out[0])} = {inputs[arg[0]]};")
            elif op == cs.OP_OUTPUT:
                body.append(f"{targets[out[1]]} = {wv(arg[0])};")
            elif op in _BINARY:
                ops += 1
                body.append(f"{wv(out[0])} = {wv(arg[0])} {_BINARY[op]} {wv(arg[1])};")
            elif op == cs.OP_NEG:
                ops += 1
                body.append(f"{wv(out[0])} = -{wv(arg[0])};")
            elif op == cs.OP_SQ:
                ops += 1
                body.append(f"{wv(out[0])} = {wv(arg[0])} * {wv(arg[0])};")
            elif op == cs.OP_TWICE:
                ops += 1
                body.append(f"{wv(out[0])} = {wv(arg[0])} + {wv(arg[0])};")
            elif op == cs.OP_INV:
                ops += 1
                body.append(f"{wv(out[0])} = {macro}_R(1.0) / {wv(arg[0])};")
            elif op == cs.OP_SIGN:
                ops += 1
                x = wv(arg[0])
                body.append(f"{wv(out[0])} = ({R})(({x} > {macro}_R(0.0)) - "
                            f"({x} < {macro}_R(0.0)));")
            elif op in _UNARY_FN:
                ops += 1
                body.append(f"{wv(out[0])} = {macro}_{_UNARY_FN[op]}({wv(arg[0])});")
            else:
                raise NotImplementedError(f"CasADi operation {op} has no C translation")
        pr.ops += ops
        size = max(fn.sz_w(), 1)
        return ["    {", f"        {R} {wname}[{size}];"] + [f"        {line}" for line in body] + \
            ["    }"]
