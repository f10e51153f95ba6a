"""The numpy evaluator of SX functions (vsplan.vectorized) against CasADi's own evaluation
(``Function.map``, a different implementation of the same instruction list)."""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from vsplan import planner as pl
from vsplan.geometry import Pose, matrix_from_rotvec
from vsplan.scenario import load_scenario
from vsplan.vectorized import _BINARY, _UNARY, vectorize

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"



def _by_map(f, *args, n):
    return [np.array(v) for v in f.map(n)(*args)] if f.n_out() > 1 else [np.array(f.map(n)(*args))]


def test_every_operation_matches_casadi():
    """Each operation the evaluator knows, on inputs that vary per point (x) and fixed ones (c),
    including zeros, negatives and values outside a function's domain (nan, inf)."""
    x, c = ca.SX.sym("x", 2), ca.SX.sym("c")
    a, b = x[0], x[1] * c
    ops = {ca.OP_ASSIGN: a, ca.OP_NEG: -a, ca.OP_EXP: ca.exp(a), ca.OP_LOG: ca.log(a),
           ca.OP_SQRT: ca.sqrt(a), ca.OP_SQ: a ** 2, ca.OP_TWICE: 2 * a, ca.OP_SIN: ca.sin(a),
           ca.OP_COS: ca.cos(a), ca.OP_TAN: ca.tan(a), ca.OP_ASIN: ca.asin(a),
           ca.OP_ACOS: ca.acos(a), ca.OP_ATAN: ca.atan(a), ca.OP_FLOOR: ca.floor(a),
           ca.OP_CEIL: ca.ceil(a), ca.OP_FABS: ca.fabs(a), ca.OP_SIGN: ca.sign(a),
           ca.OP_INV: 1 / a, ca.OP_NOT: ca.logic_not(a), ca.OP_SINH: ca.sinh(a),
           ca.OP_COSH: ca.cosh(a), ca.OP_TANH: ca.tanh(a), ca.OP_ASINH: ca.asinh(a),
           ca.OP_ACOSH: ca.acosh(a), ca.OP_ATANH: ca.atanh(a), ca.OP_LOG1P: ca.log1p(a),
           ca.OP_EXPM1: ca.expm1(a),
           ca.OP_ADD: a + b, ca.OP_SUB: a - b, ca.OP_MUL: a * b, ca.OP_DIV: a / b,
           ca.OP_POW: a ** b, ca.OP_CONSTPOW: a ** 3.5, ca.OP_LT: a < b, ca.OP_LE: a <= b,
           ca.OP_EQ: a == b, ca.OP_NE: a != b, ca.OP_AND: ca.logic_and(a, b),
           ca.OP_OR: ca.logic_or(a, b), ca.OP_FMOD: ca.fmod(a, b),
           ca.OP_COPYSIGN: ca.copysign(a, b), ca.OP_FMIN: ca.fmin(a, b),
           ca.OP_FMAX: ca.fmax(a, b), ca.OP_ATAN2: ca.atan2(a, b), ca.OP_HYPOT: ca.hypot(a, b),
           ca.OP_IF_ELSE_ZERO: ca.if_else(a > 0.3, b, 0)}
    assert set(ops) == set(_UNARY) | set(_BINARY)
    # Comparisons added to each other: 0/1 numbers, not booleans (True + True is 2).
    e = ca.vertcat(*ops.values(), (a < b) + (a <= b) + (b > -1), 7.0)
    f = ca.Function("f", [x, c], [e, ca.reshape(e[:6], 2, 3)])
    used = {f.instruction_id(k) for k in range(f.n_instructions())}
    # Each operation really occurs in the instruction list (but OP_ASSIGN, a plain copy, which
    # CasADi emits for none of these expressions).
    assert set(ops) - {ca.OP_ASSIGN} <= used
    vec = vectorize(f)
    assert vec is not None
    rng = np.random.default_rng(3)
    X = np.vstack([np.r_[0.0, -1.0, 1.0, 0.5, rng.uniform(-3, 3, 60)],
                   np.r_[0.0, 1.0, -1.0, 0.5, rng.uniform(-3, 3, 60)]])
    with np.errstate(all="ignore"):
        got = vec(X, 0.7)
    want = _by_map(f, X, 0.7, n=X.shape[1])
    assert got[0].shape == want[0].shape and got[1].shape == (6, X.shape[1])
    np.testing.assert_allclose(got[0], want[0], rtol=1e-13, atol=1e-13, equal_nan=True)
    # Matrix output: numel rows (column-major nonzeros); the map puts point j's (2, 3) block
    # in columns 3j .. 3j + 2.
    W, n = want[1], X.shape[1]
    ref = np.array([[W[k % 2, 3 * j + k // 2] for j in range(n)] for k in range(6)])
    np.testing.assert_allclose(got[1], ref, rtol=1e-13, atol=1e-13, equal_nan=True)


def test_unknown_operation_is_refused():
    x = ca.MX.sym("x")
    assert vectorize(ca.Function("f", [x], [ca.sin(x)])) is None  # not an SX function


@pytest.mark.parametrize("name", ["paper_sphere_points_obstacle.yaml", "obstacle_course.yaml",
                                  "paper_three_spheres.yaml"])
def test_planner_margins_match_casadi(name):
    """The report margins along a random path and at random poses (pose_margins), with
    boxes, balls and the visibility rows where the scene has them."""
    scene = load_scenario(SCENARIOS / name)
    problem = pl.problem_from_scenario(scene, scene.initial, scene.desired)
    st = pl._structure(problem)
    mm = pl.margin_model(st)
    vec = pl._pose_margins_vectorized(pl._margin_structure(st))
    # with visibility rows: each clearance function once over its pairs (what is checked below)
    assert vec is not None and isinstance(vec, pl._BatchedSights) == st.visibility
    pvec = mm.params.pack(pl._param_values(problem, st))
    rng = np.random.default_rng(1)
    x = 0.4 * rng.normal(size=st.shape.size)
    w = np.linspace(0, 1, 301).reshape(1, -1)
    want = np.array(mm.margins_fn.map(w.shape[1])(w, x, pvec))
    np.testing.assert_allclose(pl.evaluate_margins(mm, pvec, x, w), want, rtol=1e-12, atol=1e-10)
    poses = [Pose(matrix_from_rotvec(rng.normal(size=3) * 0.5), rng.normal(size=3))
             for _ in range(pl.VECTORIZE_FROM)]
    rows, _, M = pl.pose_margins(problem, poses)
    fn, _, params = pl._pose_margins_function(pl._margin_structure(st))
    pv = params.pack(pl._param_values(problem, pl._margin_structure(st)))
    ref = np.array(fn.map(len(poses))(np.array([p.R.ravel(order="F") for p in poses]).T,
                                      np.array([p.t for p in poses]).T, pv))
    assert M.shape == (len(rows), len(poses))
    np.testing.assert_allclose(M, ref, rtol=1e-12, atol=1e-10)
