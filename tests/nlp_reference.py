"""The planner's NLP as one whole CasADi graph, before planner.build's lifting and assembly.

``unlifted_nlp(built)`` maps the per-point margin function ``built.nlp_fn`` over every point
of the grid and takes the objective from the path coefficients alone: x (path coefficients,
then separators), p, f and g (every margin row at every point, as nlp_fn gives them). It is
what IPOPT solves, written the obvious way; tests/test_planner.py differentiates it by AD as
the reference of the assembled derivatives, and scripts/bench.py evaluates it for SciPy
(finite differences) and for IPOPT's options (scripts put tests/ on sys.path, as fuzz.py does).
"""

from __future__ import annotations

import casadi as ca

from vsplan import planner


def unlifted_nlp(built) -> dict:
    """{x, p, f, g} (MX) of a planner.build result: margins of nlp_fn at every grid point."""
    st = built.structure
    n_path, n_sep, N = st.n_path, planner.n_separators(st), len(built.grid)
    X, P = ca.MX.sym("x", built.n_x), ca.MX.sym("p", built.params.size)
    g = ca.vec(built.nlp_fn.map(N)(ca.DM(built.grid).T, X[:n_path],
                                   ca.reshape(X[n_path:], 4, n_sep * N), P))
    f = planner._point_functions(st)[3](X[:n_path], P)[0]
    return {"x": X, "p": P, "f": f, "g": g}
