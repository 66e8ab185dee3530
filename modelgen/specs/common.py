"""Shared pieces of spec parsing: the Parameter record, number and key checks, identifiers,
the expression parser, numbers that may be expressions over `[constants]`, and the table of
serial-chain extras. Every kind's module imports from here, none from another kind."""
from __future__ import annotations

import math
import re
from math import comb
from dataclasses import dataclass

import sympy as sp
from sympy.core.function import AppliedUndef
from sympy.parsing.sympy_parser import (
    convert_xor,
    parse_expr,
    standard_transformations,
)

from .. import untrusted
from ..errors import SpecError

NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
SYMBOL_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")

# Functions and constants an expression may use; everything else must be a joint,
# parameter or constant of the spec.
EXPRESSION_FUNCTIONS = {
    "sin": sp.sin,
    "cos": sp.cos,
    "tan": sp.tan,
    "exp": sp.exp,
    "sqrt": sp.sqrt,
    "pi": sp.pi,
}
# Names that would collide with C identifiers used by the generated code.
RESERVED_NAMES = set(EXPRESSION_FUNCTIONS) | {
    "q", "qd", "v", "a", "x", "f", "tau", "theta", "M", "C", "G", "Y", "F", "Gw",
    "E", "I", "S", "N", "O", "Q",  # SymPy singletons and C keywords-like names
    "int", "double", "float", "const", "return", "void", "if", "for", "while",
}

@dataclass(frozen=True)
class Parameter:
    """One estimated parameter theta_i with its true value, initial estimate and bounds."""

    name: str
    true: float
    initial: float
    bounds: tuple[float, float]

def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)

def _finite_number(path, key, value) -> float:
    if not _is_number(value):
        raise SpecError(path, key, f"expected a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise SpecError(path, key, f"must be finite, got {value!r}")
    return untrusted.check_real(SpecError, path, key, value)

def _unknown_keys(path, prefix, table: dict, allowed: set):
    extra = sorted(set(table) - allowed)
    if extra:
        where = f"{prefix}.{extra[0]}" if prefix else extra[0]
        raise SpecError(path, where, f"unknown key (allowed: {', '.join(sorted(allowed))})")


# Names the derivation and the emitter make up themselves (velocities <joint>_dot, regressor
# arguments v_<joint>, a_<joint>, torques tau_<i>): user names must not collide with them.
DERIVED_NAME_RE = re.compile(r"^(v_|a_|tau_).*|.*_dot$")
MAX_EXPONENT = 64

def _identifier(path, key, value, pattern=SYMBOL_RE) -> str:
    if not isinstance(value, str):
        raise SpecError(path, key, f"expected a string, got {type(value).__name__} {value!r}")
    if not pattern.match(value):
        raise SpecError(path, key, f"{value!r} is not a valid name (pattern {pattern.pattern})")
    untrusted.check_c_name(SpecError, path, key, value)
    if value in RESERVED_NAMES or DERIVED_NAME_RE.match(value):
        raise SpecError(path, key, f"{value!r} is a reserved name (names ending in _dot or "
                        "starting with v_, a_, tau_ are used by the derivation)")
    return value

def _check_numbers(path, key, text, expr):
    """Reject exponents that would blow up, numbers the float build cannot hold, and trees
    beyond the expression budget (untrusted.MAX_EXPRESSION_NODES / _DEPTH)."""
    nodes, stack = 0, [(expr, 1)]
    while stack:
        node, depth = stack.pop()
        nodes += 1
        if nodes > untrusted.MAX_EXPRESSION_NODES or depth > untrusted.MAX_EXPRESSION_DEPTH:
            raise SpecError(path, key, f"expression {text[:40]!r}... exceeds the expression "
                            f"budget ({untrusted.MAX_EXPRESSION_NODES} nodes, nesting "
                            f"{untrusted.MAX_EXPRESSION_DEPTH})")
        stack.extend((arg, depth + 1) for arg in node.args)
        if isinstance(node, sp.Pow) and node.exp.is_number and (
                not node.exp.is_Number or abs(node.exp) > MAX_EXPONENT):
            raise SpecError(path, key, f"exponent {node.exp} in {text!r} is too large or not a "
                            f"plain number (at most {MAX_EXPONENT})")
        if isinstance(node, sp.Number):
            if not node.is_finite:
                raise SpecError(path, key, f"number {node} in {text!r} is not finite")
            problem = untrusted.real_range_problem(node)
            if problem:
                raise SpecError(path, key, f"number in {text!r}: {problem}")

def expanded_terms(expr) -> int:
    """An upper bound on the number of terms of sp.expand(expr): sums add, products multiply,
    a k-th power of t terms has at most C(t + k - 1, k) (the derivation multiplies out)."""
    if expr.is_Add:
        return sum(expanded_terms(a) for a in expr.args)
    if expr.is_Mul:
        return math.prod(expanded_terms(a) for a in expr.args)
    if expr.is_Pow and expr.exp.is_Integer and expr.exp > 0:
        t, k = expanded_terms(expr.base), int(expr.exp)
        return comb(t + k - 1, k) if t > 1 else 1
    return 1

def parse_expression(path, key, text, symbols: dict) -> sp.Expr:
    """Parse one expression string; every name must be in `symbols` or EXPRESSION_FUNCTIONS."""
    if _is_number(text):
        text = repr(text)
    if not isinstance(text, str):
        raise SpecError(path, key, f"expected an expression string, got {type(text).__name__}")
    if not text.strip():
        raise SpecError(path, key, "empty expression")
    if len(text) > untrusted.MAX_EXPRESSION_CHARS:
        raise SpecError(path, key, f"expression of {len(text)} characters (at most "
                        f"{untrusted.MAX_EXPRESSION_CHARS})")
    if "__" in text or any(c in text for c in ";:'\"[]{}\\@=<>!&|~`$#"):
        raise SpecError(path, key, f"expression {text!r} contains characters that are not allowed")
    local = dict(EXPRESSION_FUNCTIONS)
    local.update(symbols)
    global_dict = {}
    exec("from sympy import Integer, Float, Rational, Symbol, Function, Add, Mul, Pow", global_dict)
    transformations = standard_transformations + (convert_xor,)
    try:  # first unevaluated, to refuse huge powers before SymPy evaluates them
        raw = parse_expr(text, local_dict=local, global_dict=dict(global_dict),
                         transformations=transformations, evaluate=False)
    except Exception as exc:  # SymPy raises many types for bad syntax
        raise SpecError(path, key, f"cannot parse expression {text!r}: {exc}") from None
    if not isinstance(raw, sp.Expr):
        raise SpecError(path, key, f"{text!r} is not a scalar expression")
    _check_numbers(path, key, text, raw)
    try:
        expr = parse_expr(text, local_dict=local, global_dict=global_dict,
                          transformations=transformations, evaluate=True)
    except Exception as exc:
        raise SpecError(path, key, f"cannot parse expression {text!r}: {exc}") from None
    if not isinstance(expr, sp.Expr):
        raise SpecError(path, key, f"{text!r} is not a scalar expression")
    _check_numbers(path, key, text, expr)
    if expr.has(sp.I) or expr.is_real is False:
        raise SpecError(path, key, f"expression {text!r} is not real")
    undefined = sorted(str(f.func) for f in expr.atoms(AppliedUndef))
    if undefined:
        raise SpecError(path, key, f"unknown function {undefined[0]!r} in {text!r}")
    unknown = sorted(str(s) for s in expr.free_symbols if str(s) not in symbols)
    if unknown:
        raise SpecError(path, key, f"unknown symbol {unknown[0]!r} in {text!r}")
    if expr.has(sp.zoo, sp.oo, -sp.oo, sp.nan):
        raise SpecError(path, key, f"expression {text!r} is not finite")
    terms = expanded_terms(expr)
    if terms > untrusted.MAX_EXPANDED_TERMS:
        raise SpecError(path, key, f"expression {text[:60]!r} multiplies out to up to {terms} "
                        f"terms (expression budget: {untrusted.MAX_EXPANDED_TERMS})")
    return expr


# serial-chain extras: spec name -> the link quantity it adds to the regressor
EXTRAS = {"rotor_inertia": "ia", "viscous": "fv", "coulomb": "fc"}

def _number(path, key, value, constants) -> float:
    if isinstance(value, bool):
        raise SpecError(path, key, f"expected a number, got {value!r}")
    if isinstance(value, (int, float)):
        out = float(value)
    else:
        symbols = {c: sp.Symbol(c, real=True) for c in constants}
        expr = parse_expression(path, key, value, symbols)
        expr = expr.subs({sp.Symbol(c, real=True): v for c, v in constants.items()})
        if expr.free_symbols:
            raise SpecError(path, key, f"{value!r} must evaluate to a number")
        out = float(expr)
    if not math.isfinite(out) or abs(out) > 1e12:
        raise SpecError(path, key, f"must be a finite number of sensible size, got {out!r}")
    return untrusted.check_real(SpecError, path, key, out)

def _vector(path, key, value, size, constants):
    if not isinstance(value, list) or len(value) != size:
        raise SpecError(path, key, f"expected a list of {size} numbers")
    return [_number(path, f"{key}[{i}]", v, constants) for i, v in enumerate(value)]
