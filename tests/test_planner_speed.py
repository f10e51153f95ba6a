"""The planner's speed-ups keep it exact and its verdicts honest (issue #16).

* Derivatives taken in the point's pose numbers and chained (planner._point_derivatives)
  against central finite differences of the NLP margins themselves.
* The exchange's coarse-to-fine search of the dense grid finds the full grid's local minima.
* A phase-1 verdict on an infeasible scene names constraints that the independent cone formula
  (plan_oracle.cone_gap_deg) finds violated on the returned path.
* A solve stopped by a limit is plan_failed, never infeasible.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from plan_oracle import cone_gap_deg, in_frame
from vsplan import planner, transcription
from vsplan.scenario import load_scenario

SCENES = Path(__file__).resolve().parent.parent / "scenarios"


def _problem(name: str, **planner_cfg):
    s = load_scenario(SCENES / name)
    s = replace(s, planner=replace(s.planner, **planner_cfg))
    return s, planner.problem_from_scenario(s, s.initial, s.desired)


def test_chained_derivatives_match_finite_differences(record_error):
    """§4.1 (separating planes): dg/dx, dg/ds and the Lagrangian Hessian blocks at a random
    point against central differences of nlp_fn (the margins before any differentiation)."""
    _, problem = _problem("paper_sphere_points_obstacle.yaml")
    st = planner._structure(problem)
    params, nlp_fn, *_, groups, _ = planner._point_functions(replace(st, collocation=1))
    (_, _, jac, hess), = groups  # a camera path: one row group
    rng = np.random.default_rng(3)
    p = params.pack(planner._param_values(problem, st))
    n_path, n_sep = st.n_path, planner.n_separators(st)
    x = 0.2 * rng.standard_normal(n_path)
    s = rng.standard_normal((4, n_sep))
    w = 0.37
    g = lambda x_, s_: np.array(nlp_fn(w, x_, s_, p)).ravel()  # noqa: E731
    lam = rng.standard_normal(g(x, s).size)
    _, Jx, Js = (np.array(ca_m) for ca_m in jac(w, x, s, p))
    Hxx, Hxs, Hss = (np.array(ca_m) for ca_m in hess(w, x, s, p, lam))
    h = 1e-6
    z = np.concatenate([x, s.ravel(order="F")])

    def split(z_):
        return z_[:n_path], z_[n_path:].reshape(4, n_sep, order="F")

    J_fd = np.column_stack([(g(*split(z + h * e)) - g(*split(z - h * e))) / (2 * h)
                            for e in np.eye(z.size)])
    J = np.hstack([Jx, Js])
    err_j = np.max(np.abs(J - J_fd)) / max(1.0, np.max(np.abs(J_fd)))
    grad = lambda z_: np.hstack([np.array(m) for m in jac(w, *split(z_), p)[1:]]).T @ lam  # noqa: E731
    H_fd = np.column_stack([(grad(z + h * e) - grad(z - h * e)) / (2 * h) for e in np.eye(z.size)])
    H = np.block([[Hxx, Hxs], [Hxs.T, Hss]])
    iu = np.triu_indices(z.size)
    err_h = np.max(np.abs(H[iu] - H_fd[iu])) / max(1.0, np.max(np.abs(H_fd)))
    record_error("chained point Jacobian vs central FD (rel)", err_j)
    record_error("chained point Hessian vs central FD of the Jacobian (rel)", err_h)
    assert err_j < 1e-6 and err_h < 1e-5


def test_coarse_to_fine_finds_the_full_grid_minima():
    """Rows with dips of several widths: every minimum below the threshold that a coarse sample
    brackets is found at the same dense sample, with the same value, as on the full grid."""
    w = np.linspace(0, 1, 2001)
    centres, widths = [0.13, 0.5, 0.77, 0.31], [0.02, 0.05, 0.01, 0.2]
    S = np.array([1 - 1.5 * np.exp(-((w - c) / d) ** 2) for c, d in zip(centres, widths)])
    threshold = np.zeros(len(S))
    slack, idx = transcription.coarse_to_fine(lambda i: S[:, i], len(w), threshold)
    assert np.all(np.diff(idx) > 0) and np.array_equal(slack, S[:, idx])
    found = {r: int(idx[j]) for r, j in transcription.local_minima(slack, threshold)}
    full = {r: j for r, j in transcription.local_minima(S, threshold)}
    assert found == full and len(full) == len(S)


def test_infeasible_ring_names_constraints_that_fail_on_its_path():
    """The ring (no path exists, scenarios/infeasible_ring.yaml): the verdict is infeasible and
    every occlusion it names is violated by that much on the plan's own path, per the cone
    formula of the oracle."""
    _, problem = _problem("infeasible_ring.yaml", max_cpu_time=300.0)
    plan = planner.plan_path(problem)
    assert plan.status == "infeasible" and not plan.success and plan.violations
    assert plan.starts["phase_one"]["worst_scaled_shortfall"] > 0
    named = [v for v in plan.violations if v["constraint"] in plan.message]
    assert named and all(v["kind"] == "occlusion" for v in named)
    C, r = problem.target.centers, problem.target.radii
    for v in named:
        i, j = (int(a.split("[")[1].rstrip("]")) for a in v["constraint"].split()[1].split("/"))
        pose = plan.pose(v["w"])
        o = in_frame(pose.R, pose.t, C)
        gap = cone_gap_deg(o[i], r[i], o[j], r[j])
        assert abs(gap - v["margin"]) < 1e-6 and gap < v["required"]


def test_a_solve_stopped_by_its_limit_is_not_called_infeasible():
    _, problem = _problem("paper_three_spheres.yaml", max_iter=3)
    plan = planner.plan_path(problem)
    assert plan.status == "plan_failed" and "Maximum_Iterations_Exceeded" in plan.message


def test_a_failed_polish_where_a_coarse_path_holds_is_not_called_infeasible(monkeypatch):
    """Every solve but phase 1 reports IPOPT's local Infeasible_Problem_Detected; phase 1
    finds a path that holds every margin on its coarse grid (the scene plans), so the verdict
    is plan_failed and says so (seen on a 180 deg turn: a cold exchange round ended so)."""
    _, problem = _problem("paper_three_spheres.yaml")
    solve_once = planner._solve_once

    def failing(built, *args, **kwargs):
        a = solve_once(built, *args, **kwargs)
        if built.structure.elastic:
            return a
        return replace(a, solver_status="Infeasible_Problem_Detected", solver_success=False)

    monkeypatch.setattr(planner, "_solve_once", failing)
    plan = planner.plan_path(problem)
    assert plan.status == "plan_failed" and not plan.success, plan.message
    assert "Infeasible_Problem_Detected" in plan.message and "coarse grid" in plan.message


def test_screening_build_reuses_the_per_point_derivatives():
    """The screening's coarse NLP (another N and iteration cap) and the exchange's NLPs use
    the per-point derivatives of the plan's own structure: derived once, not per cap."""
    _, problem = _problem("paper_sphere_points_obstacle.yaml")
    st = planner._structure(problem)
    planner._derived.cache_clear()
    planner.build(replace(st, collocation=7))
    planner.build(replace(st, collocation=4, max_iter=planner.SCREEN_MAX_ITER, max_cpu_time=1.0))
    planner.build(replace(st, collocation=3), transcription.cover(st.n_rows, 3))
    assert planner._derived.cache_info().misses == 1
    # what the derivatives do depend on still tells them apart
    planner.build(replace(st, collocation=4, objective="none"))
    assert planner._derived.cache_info().misses == 2
