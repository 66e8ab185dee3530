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
    `early_lines`, `late_lines` (the late part is evaluated after the values named by
    `late_symbols` are known). Early and late share one scope and one common-subexpression
    graph, so the late part reuses what the early part computed (sin/cos of q, the RNEA's
    kinematics): early_lines open the scope and late_lines close it. The work array is then
    larger than either part's alone (Panda's ekf_model: 470 values, 3.8 KB in double)."""

    def __init__(self, printer, real: str, early: list, late: list = (), late_symbols=()):
        self.printer = printer
        self.real = real
        late = list(late)
        if late:
            self.early_lines, self.late_lines = self._shared(early, late, late_symbols)
        else:
            self.early_lines = self._lines(early, "w") if early else []
            self.late_lines = []

    @staticmethod
    def _function(assignments, live):
        exprs = cs.densify(cs.cse(cs.vertcat(*[cs.SX(e) for _, e in assignments])))
        symbols = cs.symvar(exprs)
        return cs.Function("k", symbols, [exprs], {"live_variables": live}), symbols

    def _lines(self, assignments, wname):
        fn, symbols = self._function(assignments, True)
        order = range(fn.n_instructions())
        body = self._print(fn, order, [t for t, _ in assignments], symbols, wname,
                           lambda slot: slot)
        return self._scope(wname, max(fn.sz_w(), 1)) + body + ["    }"]

    def _scope(self, wname, size):
        return ["    {", f"        {self.real} {wname}[{size}];"]

    def _shared(self, early, late, late_symbols):
        """One graph for early + late: every instruction that depends on a late symbol moves
        after the early ones, and so does every early one only they read; work-vector slots are
        then re-assigned for that order (a slot is reused once its last reader has run)."""
        ne = len(early)
        assignments = early + late
        fn, symbols = self._function(assignments, False)
        late_names = {sx_key(s) for s in late_symbols}
        late_inputs = {i for i, s in enumerate(symbols) if sx_key(s) in late_names}
        late_slots, first, second = set(), [], []
        for k in range(fn.n_instructions()):
            op, out, arg = fn.instruction_id(k), fn.instruction_output(k), fn.instruction_input(k)
            if op == cs.OP_OUTPUT:
                is_late = out[1] >= ne
                if not is_late and arg[0] in late_slots:
                    raise ValueError("an early output depends on a late symbol")
            else:
                if op == cs.OP_INPUT:
                    is_late = arg[0] in late_inputs
                else:
                    is_late = any(a in late_slots for a in _reads(op, arg))
                if is_late:
                    late_slots.add(out[0])
            (second if is_late else first).append(k)
        # an early instruction whose every reader is late moves after the solve too (in the
        # graph's order), so that it does not hold a slot across the C code in between
        readers = {}
        for k in range(fn.n_instructions()):
            op, arg = fn.instruction_id(k), fn.instruction_input(k)
            for a in _reads(op, arg):
                readers.setdefault(a, []).append(k)
        later = set(second)
        for k in reversed(first):
            if fn.instruction_id(k) != cs.OP_OUTPUT:
                rs = readers.get(fn.instruction_output(k)[0], [])
                if rs and all(r in later for r in rs):
                    later.add(k)
        first = [k for k in first if k not in later]
        second = sorted(later)
        order = first + second
        last = {}
        for pos, k in enumerate(order):
            op, arg = fn.instruction_id(k), fn.instruction_input(k)
            for a in _reads(op, arg):
                last[a] = pos
        reg, free, size = {}, [], 0
        for pos, k in enumerate(order):
            op, out, arg = fn.instruction_id(k), fn.instruction_output(k), fn.instruction_input(k)
            reads = _reads(op, arg)
            for a in dict.fromkeys(reads):
                if last[a] == pos:
                    free.append(reg[a])
            if op != cs.OP_OUTPUT:
                if free:
                    reg[out[0]] = free.pop()
                else:
                    reg[out[0]] = size
                    size += 1
                if out[0] not in last:          # never read: its slot is free again
                    free.append(reg[out[0]])
        targets = [t for t, _ in assignments]
        body = self._print(fn, order, targets, symbols, "w", reg.__getitem__)
        return (self._scope("w", max(size, 1)) + body[:len(first)],
                body[len(first):] + ["    }"])

    def _print(self, fn, order, targets, symbols, wname, slot):
        """The C lines of the instructions in `order`, work slots renamed by `slot`."""
        pr = self.printer
        R, macro = self.real, pr.macro
        inputs = [pr.symbol_map[sx_key(s)] for s in symbols]
        body = []
        ops = 0

        def wv(k):
            return f"{wname}[{slot(k)}]"
        for k in order:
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
        return [f"        {line}" for line in body]


def _reads(op, arg):
    """The work slots an instruction reads (none for constants and inputs; an output reads
    the one slot it copies)."""
    if op in (cs.OP_CONST, cs.OP_INPUT):
        return []
    if op in _BINARY:
        return [arg[0], arg[1]]
    return [arg[0]]
