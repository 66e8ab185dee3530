"""A small, deterministic C99 expression printer for SymPy expressions.

Literals are wrapped in `<NAME>_R(...)` and math functions in `<NAME>_SIN(...)` etc., so one
generated file compiles in double or float (`-D<NAME>_REAL_FLOAT`) with no silent promotion.
The printer counts the floating-point operations it emits (+ - * /, negation, and each
math-function call as one), which is the op count stamped in the generated files.
"""
from __future__ import annotations

import sympy as sp

from .untrusted import real_range_problem

FUNCTIONS = {sp.sin: "SIN", sp.cos: "COS", sp.tan: "TAN", sp.tanh: "TANH", sp.exp: "EXP",
             sp.log: "LOG"}


class LiteralRangeError(ValueError):
    """A literal of the generated code outside the float range (modelgen.untrusted)."""


class CPrinter:
    def __init__(self, prefix: str, symbol_map: dict):
        self.macro = prefix.upper()
        self.symbol_map = symbol_map
        self.ops = 0

    def literal(self, value) -> str:
        if isinstance(value, sp.Rational) and not isinstance(value, sp.Integer):
            number = float(value.p) / float(value.q)
        else:
            number = float(value)
        problem = real_range_problem(number)
        if problem:   # a number folded from the spec's: the float build could not hold it
            raise LiteralRangeError(problem)
        text = repr(number)
        if "." not in text and "e" not in text:
            text += ".0"
        return f"{self.macro}_R({text})"

    def __call__(self, expr) -> str:
        return self._print(sp.sympify(expr))

    def _print(self, e) -> str:
        if e.is_Symbol:
            return self.symbol_map[e]
        if e.is_Number:
            if e < 0:
                self.ops += 1
                return f"(-{self.literal(-e)})"
            return self.literal(e)
        if e is sp.pi or e is sp.E:
            return self.literal(sp.Float(e, 17))
        if e.is_Add:
            return self._print_add(e)
        if e.is_Mul:
            return self._print_mul(e)
        if e.is_Pow:
            return self._print_pow(e)
        if e.func in FUNCTIONS:
            self.ops += 1
            return f"{self.macro}_{FUNCTIONS[e.func]}({self._print(e.args[0])})"
        raise NotImplementedError(f"cannot print {e.func.__name__} in C: {e}")

    def _print_add(self, e) -> str:
        terms = sorted(e.args, key=sp.default_sort_key)
        out = ""
        for k, term in enumerate(terms):
            coeff, rest = term.as_coeff_Mul()
            negative = coeff.is_Number and coeff < 0
            if negative:
                text = self._print(-term)
            else:
                text = self._print(term)
            if k == 0:
                if negative:
                    self.ops += 1
                    out = f"-{text}"
                else:
                    out = text
            else:
                self.ops += 1
                out += f" - {text}" if negative else f" + {text}"
        return f"({out})"

    def _print_mul(self, e) -> str:
        coeff, rest = e.as_coeff_Mul()
        if coeff.is_Number and coeff < 0:
            self.ops += 1
            return f"(-{self._print(-e)})"
        numer, denom = [], []
        for factor in sorted(sp.Mul.make_args(e), key=sp.default_sort_key):
            base, exp = factor.as_base_exp()
            if exp.is_Number and exp < 0:
                denom.append(base if exp == -1 else sp.Pow(base, -exp, evaluate=False))
            else:
                numer.append(factor)
        num_text = [self._print(f) for f in numer] or [self.literal(1)]
        self.ops += len(num_text) - 1
        text = "*".join(num_text)
        if denom:
            den_text = [self._print(f) for f in denom]
            self.ops += len(den_text)  # one division, len-1 multiplications
            den = "*".join(den_text)
            text = f"{text}/({den})" if len(den_text) > 1 else f"{text}/{den}"
        return f"({text})" if len(num_text) > 1 or denom else text

    def _print_pow(self, e) -> str:
        base, exp = e.args
        if exp.is_Integer and exp > 0 and exp <= 8:
            b = self._print(base)
            self.ops += int(exp) - 1
            return "(" + "*".join([b] * int(exp)) + ")"
        if exp == sp.Rational(1, 2):
            self.ops += 1
            return f"{self.macro}_SQRT({self._print(base)})"
        if exp.is_Number and exp < 0:
            self.ops += 1
            return f"({self.literal(1)}/{self._print(sp.Pow(base, -exp, evaluate=False))})"
        self.ops += 1
        return f"{self.macro}_POW({self._print(base)}, {self._print(exp)})"
