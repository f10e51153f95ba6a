"""Numeric evaluation of a CasADi SX function at many points at once, vectorised by numpy.

``casadi.Function.map`` runs the function's instruction list once per point, about 17 ns per
instruction and point: the 2001-sample dense check of 24 spheres (15k instructions) took
0.5 s. Here each instruction runs once, as a numpy operation on the arrays of all points
(inputs that are the same at every point stay scalars), so the cost is the number of
instructions times a numpy call. The expressions stay CasADi's (one formula, one place:
``constraints.py``); this module only walks their instruction list, and refuses (returns
None from ``vectorize``) a function with an operation it does not know.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


def _flag(op):
    """A comparison as 0.0 / 1.0 (numpy booleans would add as logical or)."""
    return lambda *a: np.multiply(op(*a), 1.0)


_UNARY = {
    ca.OP_ASSIGN: np.positive, ca.OP_NEG: np.negative, ca.OP_EXP: np.exp, ca.OP_LOG: np.log,
    ca.OP_SQRT: np.sqrt, ca.OP_SQ: np.square, ca.OP_TWICE: lambda a: np.add(a, a),
    ca.OP_SIN: np.sin, ca.OP_COS: np.cos, ca.OP_TAN: np.tan, ca.OP_ASIN: np.arcsin,
    ca.OP_ACOS: np.arccos, ca.OP_ATAN: np.arctan, ca.OP_FLOOR: np.floor, ca.OP_CEIL: np.ceil,
    ca.OP_FABS: np.abs, ca.OP_SIGN: np.sign, ca.OP_INV: np.reciprocal,
    ca.OP_NOT: _flag(np.logical_not), ca.OP_SINH: np.sinh, ca.OP_COSH: np.cosh,
    ca.OP_TANH: np.tanh, ca.OP_ASINH: np.arcsinh, ca.OP_ACOSH: np.arccosh,
    ca.OP_ATANH: np.arctanh, ca.OP_LOG1P: np.log1p, ca.OP_EXPM1: np.expm1,
}
_BINARY = {
    ca.OP_ADD: np.add, ca.OP_SUB: np.subtract, ca.OP_MUL: np.multiply, ca.OP_DIV: np.divide,
    ca.OP_POW: np.power, ca.OP_CONSTPOW: np.power, ca.OP_LT: _flag(np.less),
    ca.OP_LE: _flag(np.less_equal), ca.OP_EQ: _flag(np.equal), ca.OP_NE: _flag(np.not_equal),
    ca.OP_AND: _flag(np.logical_and), ca.OP_OR: _flag(np.logical_or), ca.OP_FMOD: np.fmod,
    ca.OP_COPYSIGN: np.copysign, ca.OP_FMIN: np.fmin, ca.OP_FMAX: np.fmax,
    ca.OP_ATAN2: np.arctan2, ca.OP_HYPOT: np.hypot,
    ca.OP_IF_ELSE_ZERO: lambda c, x: np.where(np.not_equal(c, 0), x, 0.0),
}
_CONST, _INPUT, _OUTPUT, _UN, _BIN = range(5)


@dataclass(frozen=True)
class Vectorized:
    """An SX function's instruction list, evaluated on numpy arrays (``__call__``)."""

    program: tuple  # (kind, fn, out, a, b) per instruction
    work: int  # size of the work vector
    n_in: tuple  # nonzeros of each input
    out_rows: tuple  # per output: its dense positions (column-major) of the nonzeros
    out_size: tuple  # per output: numel

    def __call__(self, *args) -> list[np.ndarray]:
        """Outputs (numel, n) at n points; arg k is (nnz_k,) for an input that is the same at
        every point, or (nnz_k, n) for one that varies."""
        ins = []
        n = 1
        for a, k in zip(args, self.n_in):
            a = np.asarray(a, float)
            a = a.reshape(k, -1) if a.size != k else a.reshape(k)
            if a.ndim == 2:
                n = max(n, a.shape[1])
            ins.append(list(a) if a.ndim == 2 else [float(v) for v in a])
        w = [0.0] * self.work
        outs = [np.zeros((m, n)) for m in self.out_size]
        with np.errstate(all="ignore"):  # CasADi returns inf / nan there too
            for kind, fn, o, a, b in self.program:
                if kind == _BIN:
                    w[o] = fn(w[a], w[b])
                elif kind == _UN:
                    w[o] = fn(w[a])
                elif kind == _INPUT:
                    w[o] = ins[a][b]
                elif kind == _CONST:
                    w[o] = a
                else:
                    outs[a][self.out_rows[a][b]] = w[o]
        return outs


def vectorize(f: ca.Function) -> Vectorized | None:
    """The numpy evaluator of an SX function, or None if it uses an operation not covered
    here (calls, for instance): then use ``f.map``."""
    if not f.is_a("SXFunction"):
        return None
    program = []
    for k in range(f.n_instructions()):
        op, ins, outs = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_CONST:
            program.append((_CONST, None, outs[0], float(f.instruction_constant(k)), 0))
        elif op == ca.OP_INPUT:
            program.append((_INPUT, None, outs[0], ins[0], ins[1]))
        elif op == ca.OP_OUTPUT:
            program.append((_OUTPUT, None, ins[0], outs[0], outs[1]))
        elif op in _BINARY:
            program.append((_BIN, _BINARY[op], outs[0], ins[0], ins[1]))
        elif op in _UNARY:
            program.append((_UN, _UNARY[op], outs[0], ins[0], 0))
        else:
            return None
    rows = tuple(tuple(f.sparsity_out(i).find()) for i in range(f.n_out()))
    return Vectorized(tuple(program), int(f.sz_w()), tuple(f.nnz_in(i) for i in range(f.n_in())),
                      rows, tuple(f.numel_out(i) for i in range(f.n_out())))
