"""The planner's speed-ups keep it exact and its verdicts honest (issue #16).

* Derivatives taken in the point's pose numbers (planner._point_derivatives), as IPOPT's
  lifted NLP holds them and chained into the path coefficients (sqpmethod), against central
  finite differences of the NLP margins themselves.
* The exchange's coarse-to-fine search of the dense grid finds the full grid's local minima.
* A phase-1 verdict on an infeasible scene names constraints that the independent formulas
  (plan_oracle.cone_gap_deg, tangent_pixel_extremes) find violated on the returned path.
* A solve stopped by a limit is plan_failed, never infeasible.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from plan_oracle import cone_gap_deg, in_frame, tangent_pixel_extremes
from vsplan import planner, transcription
from vsplan.scenario import load_scenario

SCENES = Path(__file__).resolve().parent.parent / "scenarios"


OVERRUN_SLACK_S = 0.25  # a plan's time past planner.max_cpu_time beyond its builds and checks


def _problem(name: str, **planner_cfg):
    s = load_scenario(SCENES / name)
    s = replace(s, planner=replace(s.planner, **planner_cfg))
    return s, planner.problem_from_scenario(s, s.initial, s.desired)


@pytest.mark.parametrize("solver, lifted", [("ipopt", True), ("ipopt", False),
                                            ("sqpmethod", False)])
def test_point_derivatives_match_finite_differences(solver, lifted, record_error):
    """§4.1 (separating planes): a point's Jacobian and Lagrangian Hessian blocks at a random
    point against central differences of the margins before any differentiation: in the pose
    numbers y and separators (IPOPT's lifted NLP, margins inner_fn(y, s)) and, chained through
    y(x), in the path coefficients (margins nlp_fn(x, s))."""
    _, problem = _problem("paper_sphere_points_obstacle.yaml")
    st = replace(planner._structure(problem), solver=solver)
    params, nlp_fn, *_, groups, _ = planner._point_functions(st, lifted)
    mm = planner.margin_model(st)
    (_, _, jac, hess), = groups  # a camera path: one row group
    rng = np.random.default_rng(3)
    p = params.pack(planner._param_values(problem, st))
    n_sep = planner.n_separators(st)
    w = 0.37
    x = 0.2 * rng.standard_normal(st.n_path)
    if lifted:
        z0 = np.array(mm.pose_fn(w, x, p)).ravel()
        g = lambda z_, s_: np.array(mm.inner_fn(z_, s_, w, p)).ravel()  # noqa: E731
    else:
        z0 = x
        g = lambda z_, s_: np.array(nlp_fn(w, z_, s_, p)).ravel()  # noqa: E731
    n_z = z0.size
    s = rng.standard_normal((4, n_sep))
    lam = rng.standard_normal(g(z0, s).size)
    _, Jz, Js = (np.array(ca_m) for ca_m in jac(w, z0, s, p))
    Hzz, Hzs, Hss = (np.array(ca_m) for ca_m in hess(w, z0, s, p, lam))
    h = 1e-6
    v = np.concatenate([z0, s.ravel(order="F")])

    def split(v_):
        return v_[:n_z], v_[n_z:].reshape(4, n_sep, order="F")

    J_fd = np.column_stack([(g(*split(v + h * e)) - g(*split(v - h * e))) / (2 * h)
                            for e in np.eye(v.size)])
    J = np.hstack([Jz, Js])
    err_j = np.max(np.abs(J - J_fd)) / max(1.0, np.max(np.abs(J_fd)))
    grad = lambda v_: np.hstack([np.array(m) for m in jac(w, *split(v_), p)[1:]]).T @ lam  # noqa: E731
    H_fd = np.column_stack([(grad(v + h * e) - grad(v - h * e)) / (2 * h) for e in np.eye(v.size)])
    H = np.block([[Hzz, Hzs], [Hzs.T, Hss]])
    iu = np.triu_indices(v.size)
    err_h = np.max(np.abs(H[iu] - H_fd[iu])) / max(1.0, np.max(np.abs(H_fd)))
    name = f"{solver}, {'in y' if lifted else 'chained to x'}"
    record_error(f"point Jacobian vs central FD ({name}, rel)", err_j)
    record_error(f"point Hessian vs central FD of the Jacobian ({name}, rel)", err_h)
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
    every occlusion or image-border row it names is violated by that much on the plan's own
    path, per the oracle's formulas (cone angles; tangent-ray pixel extremes). Which rows block
    depends on the local optimum phase 1 reaches (occlusion rows, or image borders where the
    path keeps the spheres apart)."""
    _, problem = _problem("infeasible_ring.yaml", max_cpu_time=300.0)
    plan = planner.plan_path(problem)
    assert plan.status == "infeasible" and not plan.success and plan.violations
    assert plan.starts["phase_one"]["worst_scaled_shortfall"] > 0
    named = [v for v in plan.violations if v["constraint"] in plan.message]
    assert named and all(v["kind"] in ("occlusion", "fov") for v in named)
    C, r = problem.target.centers, problem.target.radii
    for v in named:
        pose = plan.pose(v["w"])
        o = in_frame(pose.R, pose.t, C)
        if v["kind"] == "occlusion":
            i, j = (int(a.split("[")[1].rstrip("]")) for a in v["constraint"].split()[1].split("/"))
            value = cone_gap_deg(o[i], r[i], o[j], r[j])
        else:  # "fov sphere[i] <border>"
            i = int(v["constraint"].split("[")[1].split("]")[0])
            u0, u1, v0, v1 = tangent_pixel_extremes(problem.K, o[i], r[i])
            value = dict(zip(planner.BORDERS, (u0, problem.width - u1, v0,
                                               problem.height - v1)))[v["constraint"].split()[-1]]
        assert abs(value - v["margin"]) < 1e-6 and value < v["required"]


def test_a_solve_stopped_by_its_limit_is_not_called_infeasible():
    _, problem = _problem("paper_three_spheres.yaml", max_iter=3)
    plan = planner.plan_path(problem)
    assert plan.status == "plan_failed" and "Maximum_Iterations_Exceeded" in plan.message


def test_a_time_limit_reached_in_the_screening_is_a_timeout_naming_it():
    """planner.max_cpu_time (the wall-clock safety net) reached before the route search
    polished anything (§4.1: its screening's first solve stops at the limit, phase 1 too):
    status timeout, not plan_failed, naming the limit and the most violated rows of the
    screened path (it raised ValueError: max() of no polish)."""
    _, problem = _problem("paper_sphere_points_obstacle.yaml", max_cpu_time=0.001)
    t0 = time.perf_counter()
    plan = planner.plan_path(problem)
    elapsed = time.perf_counter() - t0
    assert plan.status == "timeout" and not plan.success and plan.violations
    assert plan.budget["timed_out"]
    assert "planner.max_cpu_time = 0.001 s was reached" in plan.message
    assert "most violated" in plan.message
    # Past the limit only what cannot be cut runs: builds (derivations) and the dense checks
    # of the verdict, both reported; solves stop at the limit. The rest was 0.02-0.04 s on
    # §4.1, the obstacle course and the ring with limits 0.001-0.5 s (load 6).
    assert elapsed <= 0.001 + plan.build_time_s + plan.dense_check_time_s + OVERRUN_SLACK_S


def test_the_iteration_budget_decides_the_verdict_whatever_the_wall_clock(monkeypatch):
    """§4.1 with planner.iteration_budget 60 (it needs ~220): plan_failed naming the budget,
    with the same status, message, objective and iterations under a 600 s and a 60 s
    wall-clock limit (neither reached); the iterations the plan reports are the sum of every
    solver call's, counted by a spy on the solver calls, and stay within the budget."""
    seen, solve_once = [], planner._solve_once

    def spy(*args, **kwargs):
        out = solve_once(*args, **kwargs)
        seen.append(out.iterations)
        return out

    monkeypatch.setattr(planner, "_solve_once", spy)
    plans = []
    for limit in (600.0, 60.0):
        seen.clear()
        _, problem = _problem("paper_sphere_points_obstacle.yaml", iteration_budget=60,
                              max_cpu_time=limit)
        plans.append(planner.plan_path(problem))
        assert plans[-1].budget["iterations"] == sum(seen) <= 60
    a, b = plans
    assert a.status == "plan_failed" and not a.budget["timed_out"]
    assert "planner.iteration_budget = 60 solver iterations spent" in a.message
    assert (a.status, a.message, a.budget["iterations"]) == (b.status, b.message,
                                                               b.budget["iterations"])
    assert np.array_equal(a.x, b.x)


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
    """The screening's coarse NLP (another N and iteration cap) uses the per-point derivatives
    of the plan's own structure, and the exchange's NLPs (lifted) theirs: derived once per
    kind, not per N or cap (the screening's cap of 80 had derived them a second time)."""
    _, problem = _problem("paper_sphere_points_obstacle.yaml")
    st = planner._structure(problem)
    planner.build.cache_clear()  # a cached build would not ask for the derivatives at all
    planner._derived.cache_clear()
    planner.build(replace(st, collocation=7))
    planner.build(replace(st, collocation=4, max_iter=planner.SCREEN_MAX_ITER, max_cpu_time=1.0))
    assert planner._derived.cache_info().misses == 1
    planner.build(replace(st, collocation=3), transcription.cover(st.n_rows, 3))
    planner.build(replace(st, collocation=5, max_iter=7), transcription.cover(st.n_rows, 5))
    assert planner._derived.cache_info().misses == 2  # the lifted ones, once
    # what the derivatives do depend on still tells them apart
    planner.build(replace(st, collocation=4, objective="none"))
    assert planner._derived.cache_info().misses == 3


def test_warm_start_equality_multipliers_are_ipopts_own():
    """The lifted NLP's warm start (Built.eq_duals_fn: the equality rows' multipliers from the
    margin rows' alone) gives the multipliers IPOPT itself returns at a converged point of a
    §4.2 selection: a wrong sign or row order would only slow warm rounds, silently."""
    _, problem = _problem("paper_three_spheres.yaml")
    st = planner._structure(problem)
    built = planner.build(replace(st, collocation=6), transcription.cover(st.n_rows, 6))
    assert built.n_lift
    values = planner._param_values(problem, st)
    pvec = planner._point_functions(st)[0].pack(values)
    a = planner._solve_once(built, pvec, values, np.zeros(st.n_path))
    assert a.solver_success
    n_g, n_lift = built.n_g, built.n_lift
    x0 = np.concatenate([a.x, np.asarray(built.lift_fn(a.x[:st.n_path], pvec)).ravel()])
    sol = built.solver()(x0=x0, p=pvec, lbg=0.0,
                         ubg=np.concatenate([np.full(n_g, np.inf), np.zeros(n_lift)]))
    lam = np.array(sol["lam_g"]).ravel()
    ours = np.asarray(built.eq_duals_fn(np.array(sol["x"]).ravel(), pvec,
                                        np.concatenate([lam[:n_g], np.zeros(n_lift)]))).ravel()
    assert np.abs(lam[n_g:]).max() > 1e-3  # some equality row carries a multiplier
    assert np.abs(ours - lam[n_g:]).max() < 1e-7 * max(1.0, np.abs(lam[n_g:]).max())
