#!/usr/bin/env python
"""vsplan benchmarks (issue #8): planner, scaling, simulator, CLI, IPOPT options.

    python scripts/bench.py                 # full run (~25-40 min on 2 shared cores)
    python scripts/bench.py --quick         # ~10-25 min: fewer repeats, smaller sweeps
    python scripts/bench.py --json out/bench.json --sections planner,sim

Every case runs in its own subprocess (imports excluded from the timings unless stated) with
a wall-clock limit, so one slow or stuck case costs at most its limit and the peak memory
(``ru_maxrss``) is that case's own. Sections:

* planner: paper and generated scenes. NLP size, structure build (first call after
  ``build.cache_clear()``, then cached), solve time (median/min/max over repeats of
  ``plan_path(problem, solver, n_starts=1)``; the solver's own time and the whole call with
  the dense check), iterations, for IPOPT and sqpmethod; the same NLP solved by SciPy SLSQP
  with finite differences (the NLP's objective and constraints evaluated numerically through
  ``unlifted_nlp`` of tests/nlp_reference.py, no derivatives), and the SciPy / vsplan ratio
  from the same process.
* scaling: collocation N and number of spheres; time and peak memory; fitted exponents.
* sim: closed-loop steps per second of ``servo.track_plan`` (fast path and formula path).
* cli: ``vsplan solve`` wall time end to end (a fresh interpreter, imports included, bytecode
  cached as installed; one run without bytecode beside it), with each stage's time and the rest.
* options: IPOPT options on the same NLP (iterations and time each).
* transcription: ``plan_path`` (the whole plan stage: route search, every solve, dense
  checks) with ``planner.transcription: adaptive`` and ``uniform`` side by side on the issue
  #16 goal scenes (paper scenes, 24 spheres with the same dense guarantee, 176-180 deg turns
  with and without offset, the infeasible ring); rows and pairs held, rounds, times.
* assembly: CPU time of the NLP's parts on §4.2, §4.1 and 24 spheres (margin model,
  per-point derivation, uniform build, one solver creation, one 2001-sample dense check).

Timings are wall time (``perf_counter``) and CPU time of the process (``process_time``);
on a shared machine the CPU time is the steadier of the two.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import resource
import subprocess
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # nlp_reference: the planner's NLP as one graph
SCENES = ROOT / "scenarios"
PAPER = {"three_spheres": "paper_three_spheres.yaml",
         "sphere_points_obstacle": "paper_sphere_points_obstacle.yaml"}

_TURN = {"file": "turn_180_optical_axis.yaml"}
# The plan-stage scenes of issue #16's goals (sections goals and transcription).
PLAN_SCENES = [
    ("§4.2 three spheres", {"scene": {"file": PAPER["three_spheres"]}}),
    ("§4.1 sphere+points+box", {"scene": {"file": PAPER["sphere_points_obstacle"]}}),
    ("24 spheres (straight line holds)", {"scene": {"spheres": 24}}),
    ("180 deg optical axis", {"scene": _TURN}),
    ("176 deg optical axis + offset", {"scene": _TURN, "turn_deg": 176.0, "offset": [3.0, -2.0, -4.0]}),
    ("178 deg optical axis + offset", {"scene": _TURN, "turn_deg": 178.0, "offset": [-2.0, 3.0, -5.0]}),
    ("180 deg fly-around", {"scene": {"file": "fly_around_180.yaml"}}),
    ("infeasible ring", {"scene": {"file": "infeasible_ring.yaml"}}),
]
MARK = "BENCH_JSON "
SECTIONS = ("goals", "planner", "scaling", "sim", "cli", "options", "transcription", "assembly")


# --- scenes ------------------------------------------------------------------------------------

def sphere_scene_data(n: int, seed: int = 0, collocation: int = 50) -> dict:
    """Scenario data: n spheres on a jittered grid in a plane of the paper's three-sphere
    scene (its cameras, poses and margins), both end poses valid with slack (fov +5 px,
    occlusion +0.5 deg). Deterministic in (n, seed).

    Coplanar, so that no two spheres have to cross in the image on the way (a random 3-D
    cloud of many spheres seen from two directions 60 deg apart usually has no occlusion-free
    path: the planner then measures infeasibility, not speed). vsplan.generate stops at 12
    entities; this fills the view with up to 24 spheres for the scaling sweep.
    """
    import numpy as np
    import yaml

    from vsplan.scenario import ScenarioError, end_pose_margins, scenario_from_dict

    base = yaml.safe_load((SCENES / PAPER["three_spheres"]).read_text())
    base["name"] = f"bench-grid-{n}-spheres-seed{seed}"
    base["description"] = (f"{n} spheres on a jittered grid in a plane of the paper's "
                           "three-sphere scene (scripts/bench.py)")
    base["planner"]["collocation"] = collocation
    rng = np.random.default_rng([n, seed])
    slack = {"fov": 5.0, "occlusion": 0.5}
    # The grid's plane faces the bisector of the two optical axes (each camera sees it at
    # ~30 deg), through the paper target's centroid.
    from vsplan.geometry import matrix_from_rotvec

    axis = matrix_from_rotvec(base["poses"]["initial"]["rotvec"])[:, 2] + np.array([0.0, 0.0, 1.0])
    normal = axis / np.linalg.norm(axis)
    u = np.cross([0.0, 1.0, 0.0], normal)
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    centre = np.mean([e["center"] for e in base["target"]["spheres"]], axis=0)
    nx = int(np.ceil(np.sqrt(1.8 * n)))
    ny = int(np.ceil(n / nx))
    for attempt in range(300):
        shrink = 0.99 ** (attempt // 3)  # smaller spheres first, then a smaller grid
        wu, wv = 20.0 * shrink, 11.0 * shrink  # extent of the grid along u, v
        cu, cv = wu / nx, wv / ny
        radius = round(min(2.0, (0.2, 0.15, 0.1)[attempt % 3] * min(cu, cv)), 3)
        cells = rng.permutation(nx * ny)[:n]
        spheres = []
        for c in cells:
            i, j = divmod(int(c), ny)
            a = (i + 0.5 + rng.uniform(-0.1, 0.1)) * cu - wu / 2
            b = (j + 0.5 + rng.uniform(-0.1, 0.1)) * cv - wv / 2
            spheres.append({"center": [round(float(x), 3) for x in centre + a * u + b * v],
                            "radius": radius})
        data = {**base, "target": {"spheres": spheres, "points": []}}
        try:
            scene = scenario_from_dict(data)
        except ScenarioError:
            continue
        if all(m.value >= m.required + slack.get(m.kind, 0.0) for m in end_pose_margins(scene)):
            return data
    raise RuntimeError(f"could not place {n} spheres on the grid")


def load_scene(spec: dict):
    """A Scenario from a case spec: {"file"}, {"generate": [ns, np, no, seed]} or {"spheres": n}."""
    from dataclasses import replace

    from vsplan.scenario import load_scenario, scenario_from_dict

    if "file" in spec:
        scene = load_scenario(SCENES / spec["file"])
    elif "data" in spec:
        scene = scenario_from_dict(spec["data"])
    elif "generate" in spec:
        from vsplan.generate import generate_scenario

        scene = generate_scenario(*spec["generate"])
    else:
        scene = scenario_from_dict(sphere_scene_data(spec["spheres"], spec.get("seed", 0)))
    cfg = scene.planner
    if spec.get("collocation"):
        cfg = replace(cfg, collocation=int(spec["collocation"]))
    if spec.get("max_cpu_time"):
        cfg = replace(cfg, max_cpu_time=float(spec["max_cpu_time"]))
    if "max_refinements" in spec:
        cfg = replace(cfg, max_refinements=int(spec["max_refinements"]))
    return replace(scene, planner=cfg)


# --- helpers -----------------------------------------------------------------------------------

class Timer:
    def __enter__(self):
        self.w, self.c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.w, time.process_time() - self.c


def stats(xs: list) -> dict:
    xs = sorted(x for x in xs if x is not None and math.isfinite(x))
    if not xs:
        return {"median": None, "min": None, "max": None, "n": 0}
    n = len(xs)
    med = xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])
    return {"median": med, "min": xs[0], "max": xs[-1], "n": n}


def rss_mb() -> float:
    """Peak resident set size of this process so far (MB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class _Silenced:
    """fd 1 to /dev/null while C libraries print banners (qpOASES), Python stdout kept."""

    def __enter__(self):
        sys.stdout.flush()
        self.saved = os.dup(1)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)

    def __exit__(self, *exc):
        try:
            import ctypes
            ctypes.CDLL(None).fflush(None)
        except OSError:
            pass
        os.dup2(self.saved, 1)
        os.close(self.saved)


def _x0(built, problem, st):
    """The planner's own start: straight line plus its initial separating planes."""
    import numpy as np

    from vsplan import planner as pl

    values = pl._param_values(problem, st)
    pvec = built.params.pack(values)
    zero = np.zeros(st.shape.size)
    return np.concatenate([zero, pl._initial_separators(built, values, zero)]), pvec


# --- child cases -------------------------------------------------------------------------------

def case_planner(spec: dict) -> dict:
    """NLP size, structure build and solve times of one solver on one scene."""
    from vsplan import planner as pl

    base_rss = rss_mb()
    scene = load_scene(spec["scene"])
    problem = pl.problem_from_scenario(scene, scene.initial, scene.desired)
    solver = spec["solver"]
    st = pl._structure(problem, solver=solver)
    pl.build.cache_clear()
    with _Silenced(), Timer() as tb:
        built = pl.build(st)
    with Timer() as tc:
        pl.build(st)
    with _Silenced(), Timer() as tfirst:  # cold first plan (sqpmethod builds its coarse IPOPT too)
        first = pl.plan_path(problem, solver=solver, n_starts=1)
    row = {"scene": scene.name, "spec": spec["scene"], "solver": solver,
           "n_x": int(built.n_x), "n_g": int(built.n_g),
           "build_first_s": tb.wall, "build_first_cpu_s": tb.cpu, "build_cached_s": tc.wall,
           "first_plan_wall_s": tfirst.wall, "first_status": first.status,
           "first_collocation": first.collocation}
    solve, cpu, wall, iters, status, obj, colloc = [], [], [], [], [], [], []
    deadline = time.perf_counter() + spec.get("budget_s", 60.0)
    for _ in range(spec["repeats"]):
        if time.perf_counter() > deadline:
            break
        with _Silenced(), Timer() as tr:
            plan = pl.plan_path(problem, solver=solver, n_starts=1)
        solve.append(plan.solve_time_s)
        wall.append(tr.wall)
        cpu.append(tr.cpu)
        iters.append(plan.iterations)
        status.append(plan.status)
        obj.append(plan.objective)
        colloc.append(plan.collocation)
    row.update({"solve_s": stats(solve), "plan_wall_s": stats(wall), "plan_cpu_s": stats(cpu),
                "iterations": iters, "status": sorted(set(status)),
                "solver_status": plan.solver_status if solve else first.solver_status,
                "objective": stats(obj)["median"], "collocation_final": sorted(set(colloc)),
                "peak_rss_mb": rss_mb(), "base_rss_mb": base_rss})
    # Re-planning in a loop: the goal moved by 1 %, warm-started from the plan just made
    # (path, separators, multipliers), with the scene's own number of starts otherwise.
    from dataclasses import replace

    from vsplan.geometry import Pose

    moved = replace(problem, end=Pose(problem.end.R, problem.end.t * 1.01))
    if first.success:
        warm_solve, warm_wall, warm_iters = [], [], []
        for _ in range(spec["repeats"]):
            with _Silenced(), Timer() as tw:
                replan = pl.plan_path(moved, solver=solver, warm_start=first)
            warm_solve.append(replan.solve_time_s)
            warm_wall.append(tw.wall)
            warm_iters.append(replan.iterations)
        row.update({"replan_solve_s": stats(warm_solve), "replan_wall_s": stats(warm_wall),
                    "replan_iterations": warm_iters, "replan_status": replan.status,
                    "replan_warm": replan.starts.get("warm_start")})
    return row


def case_scipy(spec: dict) -> dict:
    """SciPy SLSQP with finite differences on one scene's NLP."""
    from vsplan import planner as pl

    scene = load_scene(spec["scene"])
    problem = pl.problem_from_scenario(scene, scene.initial, scene.desired)
    return {"scene": scene.name, **scipy_slsqp(problem, spec)}


def scipy_slsqp(problem, spec: dict) -> dict:
    """SciPy SLSQP with finite differences on the IPOPT structure's NLP (same x0, same p)."""
    import casadi as ca
    import numpy as np
    from scipy.optimize import minimize

    from nlp_reference import unlifted_nlp
    from vsplan import planner as pl

    st = pl._structure(problem, solver="ipopt")
    built = pl.build(st)
    x0, pvec = _x0(built, problem, st)
    # The NLP's own objective and constraints as two numeric functions (x, p) -> f, (x, p) -> g;
    # no derivative is used: SLSQP takes forward differences of both.
    nlp = unlifted_nlp(built)  # SX below: the fastest evaluation SciPy can get
    f_fn = ca.Function("f_only", [nlp["x"], nlp["p"]], [nlp["f"]]).expand()
    g_fn = ca.Function("g_only", [nlp["x"], nlp["p"]], [nlp["g"]]).expand()

    def f(x):
        return float(f_fn(x, pvec))

    def g(x):
        return np.asarray(g_fn(x, pvec)).ravel()

    class _Timeout(Exception):
        pass

    times, cpus, nits, res_list = [], [], [], []
    budget = spec.get("budget_s", 60.0)
    for _ in range(spec["repeats"]):
        deadline = time.perf_counter() + budget

        def stop(xk):
            if time.perf_counter() > deadline:
                raise _Timeout

        with Timer() as t:
            try:
                res = minimize(f, x0, method="SLSQP", constraints=[{"type": "ineq", "fun": g}],
                               options={"maxiter": 500}, callback=stop)
                timed_out = False
            except _Timeout:
                res, timed_out = None, True
        times.append(t.wall)
        cpus.append(t.cpu)
        if timed_out:
            break
        nits.append(int(res.nit))
        res_list.append(res)
        if t.wall > 0.25 * budget:
            break
    if not res_list:
        return {"timed_out": True, "budget_s": budget, "time_s": stats(times)}
    res = res_list[-1]
    gmin = float(np.min(g(res.x))) if built.n_g else 0.0
    return {"time_s": stats(times), "cpu_s": stats(cpus), "iterations": nits, "success": bool(res.success),
            "message": str(res.message), "objective": float(res.fun), "min_constraint": gmin,
            "feasible": gmin >= -1e-6, "nfev": int(res.nfev), "timed_out": False}


def case_scaling(spec: dict) -> dict:
    """Build and solve one (scene, N, solver) case; time and peak memory of this process."""
    from dataclasses import replace

    from vsplan import planner as pl

    base = rss_mb()
    scene = load_scene(spec["scene"])
    problem = pl.problem_from_scenario(scene, scene.initial, scene.desired)
    solver = spec["solver"]
    st = pl._structure(problem, solver=solver)
    with _Silenced(), Timer() as tb:
        built = pl.build(st)
    after_build = rss_mb()
    solve, wall, iters, status = [], [], [], []
    deadline = time.perf_counter() + spec.get("budget_s", 120.0)
    values = pl._param_values(problem, st)
    pvec = built.params.pack(values)
    detour = pl.initial_guesses(st, values, 2)[-1]  # the planner's first detour guess
    start = "straight line"
    for _ in range(spec["repeats"]):
        with _Silenced(), Timer() as tr:
            plan = pl.plan_path(problem, solver=solver, n_starts=1)
        if plan.starts.get("straight_line"):
            # The straight line is feasible, so plan_path solves nothing: time the solver
            # from the detour guess instead (it must come back to the straight line).
            start = "detour guess"
            with _Silenced(), Timer() as tr:
                a = pl._solve_start(built, pvec, values, detour)
            plan = replace(plan, solve_time_s=a.solve_time_s, iterations=a.iterations,
                           solver_status=a.solver_status)
        solve.append(plan.solve_time_s)
        wall.append(tr.wall)
        iters.append(plan.iterations)
        status.append(plan.status)
        if time.perf_counter() > deadline:
            break
    return {"scene": scene.name, "spheres": len(scene.target.spheres),
            "collocation": scene.planner.collocation, "solver": solver,
            "n_x": int(built.n_x), "n_g": int(built.n_g), "build_s": tb.wall,
            "solve_s": stats(solve), "plan_wall_s": stats(wall), "iterations": iters,
            "status": sorted(set(status)), "solver_status": plan.solver_status,
            "collocation_final": plan.collocation, "start": start, "base_rss_mb": base,
            "rss_after_build_mb": after_build, "peak_rss_mb": rss_mb()}


def case_sim(spec: dict) -> dict:
    """Closed-loop steps per second on one scene: fast path and formula path."""
    from vsplan import servo
    from vsplan.estimation import estimate_relative_pose
    from vsplan.planner import plan_scenario

    scene = load_scene(spec["scene"])
    est = estimate_relative_pose(scene, scene.seed)
    with _Silenced():
        plan = plan_scenario(scene, initial=est.initial, desired=est.desired)
    if not plan.success:
        return {"scene": scene.name, "error": f"plan failed: {plan.message}"}
    # the goal image as the pipeline measures it (a GoalImage: its frames set the settling floors)
    s_star = servo.desired_image(scene, est.s_desired, scene.control.desired_frames, 1)
    servo.track_plan(scene, plan, s_star, 1)  # warm: pose_margins structure, feature functions
    out = {"scene": scene.name}
    for label, fast, reps in (("fast", True, spec["repeats"]), ("formula", False, spec["formula_repeats"])):
        walls, cpus, steps = [], [], 0
        for r in range(reps):
            with Timer() as t:
                run = servo.track_plan(scene, plan, s_star, r + 1, fast=fast)
            walls.append(run.steps / t.wall)
            cpus.append(run.steps / t.cpu if t.cpu > 0 else None)
            steps = run.steps
        out[label] = {"steps": steps, "steps_per_s_wall": stats(walls), "steps_per_s_cpu": stats(cpus),
                      "success": run.success}
    depths = plan.centers_cam(1.0)[:, 2]
    walls = []
    for r in range(spec["repeats"]):
        with Timer() as t:
            base = servo.plain_ibvs(scene, s_star, depths, r + 1)
        walls.append(base.steps / t.wall)
    out["baseline_fast"] = {"steps": base.steps, "steps_per_s_wall": stats(walls)}
    return out


def case_options(spec: dict) -> dict:
    """IPOPT options on the planner's NLP: iterations and time from the planner's start."""
    import casadi as ca
    import numpy as np

    from nlp_reference import unlifted_nlp
    from vsplan import planner as pl

    scene = load_scene(spec["scene"])
    problem = pl.problem_from_scenario(scene, scene.initial, scene.desired)
    st = pl._structure(problem, solver="ipopt")
    built = pl.build(st)
    x0, pvec = _x0(built, problem, st)
    oracle = unlifted_nlp(built)  # the MX graph over the mapped per-point function
    base = {"print_level": 0, "sb": "yes", "max_iter": st.max_iter, "max_cpu_time": 30.0,
            "tol": 1e-8, "mu_strategy": "adaptive"}
    out = {"scene": scene.name, "n_x": int(built.n_x), "n_g": int(built.n_g), "rows": []}

    def run(name, ipopt=None, top=None, x_start=None, kw=None, reps=spec["repeats"], nlp=None):
        opts = {"expand": True, "print_time": False, "ipopt": {**base, **(ipopt or {})}, **(top or {})}
        with Timer() as tcreate:
            S = ca.nlpsol("bench", "ipopt", oracle if nlp is None else nlp, opts)
        walls, cpus = [], []
        for _ in range(reps):
            with Timer() as t:
                sol = S(**{"x0": x0 if x_start is None else x_start, "p": pvec, "lbg": 0.0,
                           "ubg": np.inf, **(kw or {})})
            walls.append(t.wall)
            cpus.append(t.cpu)
        s = S.stats()
        fevals = sum(v for k, v in s.items() if k.startswith("t_wall_nlp"))
        g = np.asarray(sol["g"]).ravel()
        row = {"name": name, "create_s": tcreate.wall, "wall_s": stats(walls), "cpu_s": stats(cpus),
               "iterations": int(s.get("iter_count", -1)), "status": str(s.get("return_status")),
               "objective": float(sol["f"]), "min_g": float(g.min()) if g.size else 0.0,
               "function_eval_s": fevals}
        out["rows"].append(row)
        return sol

    ref = run("whole graph expanded to SX (expand True; the build before per-point blocks)")
    if spec.get("only_baseline"):
        return out
    run("mu_strategy monotone", {"mu_strategy": "monotone"})
    run("alpha_for_y min-dual-infeas", {"alpha_for_y": "min-dual-infeas"})
    run("alpha_for_y safer-min-dual-infeas", {"alpha_for_y": "safer-min-dual-infeas"})
    run("alpha_for_y full", {"alpha_for_y": "full"})
    run("tol 1e-6", {"tol": 1e-6})
    run("alpha_for_y min-dual-infeas + tol 1e-6", {"alpha_for_y": "min-dual-infeas", "tol": 1e-6})
    run("mehrotra_algorithm yes", {"mehrotra_algorithm": "yes"})
    run("nlp_scaling_method none", {"nlp_scaling_method": "none"})
    run("mu_oracle probing", {"mu_oracle": "probing"})
    run("max_soc 0", {"max_soc": 0})
    run("mumps_permuting_scaling 0, mumps_scaling 0",
        {"mumps_permuting_scaling": 0, "mumps_scaling": 0})
    run("mumps_pivot_order 0 (AMD)", {"mumps_pivot_order": 0})
    # The planner's own build (a uniform grid: not lifted): per-point Jacobian/Hessian blocks
    # assembled (no expansion).
    derivs = {k: built.options[k] for k in ("jac_g", "grad_f", "hess_lag")}
    run("per-point derivative blocks (the planner's build)", top={"expand": False, **derivs},
        nlp=built.nlp)
    run("MX map graph, expand False (CasADi's MX AD)", top={"expand": False}, nlp=oracle)
    run("hessian_approximation limited-memory", {"hessian_approximation": "limited-memory"},
        reps=1)
    # Re-solving (a control loop, a campaign, a refinement): the same NLP with the goal moved
    # by 1 % of its distance, cold from the straight line vs warm from the previous solution.
    p2 = pvec.copy()
    tf = slice(3, 6)  # q_f (3), t_f (3): parameter layout of planner._Params
    p2[tf] = pvec[tf] * 1.01
    pvec_saved = pvec
    pvec = p2
    run("re-solve, goal moved 1 %: cold (straight line)")
    run("re-solve: x0 = previous solution", x_start=np.asarray(ref["x"]).ravel())
    run("re-solve: warm_start_init_point + duals",
        {"warm_start_init_point": "yes", "warm_start_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9,
         "mu_init": 1e-6},
        x_start=np.asarray(ref["x"]).ravel(),
        kw={"lam_g0": np.asarray(ref["lam_g"]).ravel(), "lam_x0": np.asarray(ref["lam_x"]).ravel()})
    pvec = pvec_saved
    # A feasible start: the IPOPT solution on a coarse grid (N = 10), its planes recomputed.
    from dataclasses import replace as _replace

    coarse_st = _replace(st, collocation=10)
    coarse = pl.build(coarse_st)
    cx0, _ = _x0(coarse, problem, coarse_st)
    with Timer() as tco:
        coarse_solver = coarse.solver()
        csol = coarse_solver(x0=cx0, p=pvec, lbg=0.0, ubg=np.inf)
    xpath = np.asarray(csol["x"]).ravel()[: st.shape.size]
    values = pl._param_values(problem, st)
    warm = np.concatenate([xpath, pl._initial_separators(built, values, xpath)])
    run("x0 = coarse (N=10) IPOPT solution", x_start=warm)
    out["rows"][-1]["coarse_solve_s"] = tco.wall
    out["rows"][-1]["coarse_iterations"] = int(coarse_solver.stats().get("iter_count", -1))
    return out





def _clear_planner_caches() -> None:
    """Every planner cache (NLPs, derivations, margin models, pose-margin functions), so a
    timed plan pays what a fresh process pays."""
    from vsplan import planner as pl

    for fn in (pl.build, pl._derived, pl._objective, pl._y_derivatives, pl._row_derivatives,
               pl._margin_model, pl._as_function, pl._report_rows, pl._pose_margins_function,
               pl._pose_margin_graph, pl._pose_margins_vectorized):
        fn.cache_clear()


def case_transcription(spec: dict) -> dict:
    """plan_path with one transcription, repeated: wall time of the whole plan stage, the
    plan's own solve / build / dense-check times, status, pairs held and rounds."""
    from dataclasses import replace

    from vsplan import planner as pl

    scene = load_scene(spec["scene"])
    if spec.get("turn_deg") is not None:  # rotate F° about its optical axis, keep the rest
        import numpy as np

        from vsplan.geometry import Pose, matrix_from_rotvec

        R0 = scene.desired.R @ matrix_from_rotvec([0, 0, np.radians(spec["turn_deg"])])
        scene = replace(scene, initial=Pose(R0, scene.desired.t + np.asarray(spec.get("offset", [0, 0, 0]), float)))
    scene = replace(scene, planner=replace(scene.planner, transcription=spec["mode"]))
    problem = pl.problem_from_scenario(scene, scene.initial, scene.desired)
    walls, cpus, plans = [], [], []
    for _ in range(spec["repeats"]):
        _clear_planner_caches()
        with Timer() as t:
            plan = pl.plan_path(problem)
        walls.append(t.wall)
        cpus.append(t.cpu)
        plans.append(plan)
    p = plans[-1]
    tr = p.transcription
    return {"mode": spec["mode"], "status": p.status, "message": p.message[:160],
            "objective": p.objective, "wall_s": stats(walls), "cpu_s": stats(cpus),
            "solve_s": stats([q.solve_time_s for q in plans]),
            "build_s": stats([q.build_time_s for q in plans]),
            "check_s": stats([q.dense_check_time_s for q in plans]),
            "pairs": tr.get("pairs"), "points": tr.get("points"), "rounds": tr.get("rounds"),
            "rows_per_point": len(p.margins), "dense_satisfied": bool(p.dense_check and p.dense_check.satisfied)}


def goals_section(quick: bool, reps: int, limit: float, cli_n: int) -> dict:
    """Issue #16's speed goals, uniform and adaptive side by side, and the scaling of both."""
    import os as _os

    out = {"load_start": _os.getloadavg()}
    print(f"\n## Issue #16 speed goals (load average at start {out['load_start'][0]:.2f})", flush=True)
    print("... goals: §4.2 solves and SciPy", file=sys.stderr, flush=True)
    out["solve_42"] = run_case("goal_solve", {"scene": {"file": PAPER["three_spheres"]}, "repeats": reps}, limit)
    out["plan"] = []
    for label, spec in PLAN_SCENES:
        row = {"label": label}
        for mode in ("uniform", "adaptive"):
            print(f"... goals: plan stage {label} {mode}", file=sys.stderr, flush=True)
            row[mode] = run_case("transcription", {**spec, "mode": mode, "repeats": 1 if quick else 3}, limit)
        out["plan"].append(row)
    out["cli"] = []
    for f in PAPER.values():
        print(f"... goals: cli {f}", file=sys.stderr, flush=True)
        out["cli"].append(cli_wall(f, cli_n, limit))
    out["scale"] = []
    ns = [3, 6, 12, 24]
    data = {n: sphere_scene_data(n) for n in ns}
    cases = [("spheres", {"data": data[n]}, {}) for n in ns]
    Ns = [25, 50, 100] if quick else [25, 50, 100, 200]
    cases += [("N", {"data": data[24], "collocation": N}, {"dense_samples": 40 * N + 1}) for N in Ns]
    for sweep, sc, extra in cases:
        for mode in ("uniform", "adaptive"):
            print(f"... goals: scaling {sweep} {len(sc['data']['target']['spheres'])} spheres "
                  f"N={sc.get('collocation', 50)} {mode}", file=sys.stderr, flush=True)
            r = run_case("goal_scale", {"scene": {**sc, "max_cpu_time": 120.0}, "mode": mode, **extra}, limit)
            r["sweep"] = sweep
            out["scale"].append(r)
    out["load_end"] = _os.getloadavg()
    print_goals(out)
    return out


def print_goals(out: dict) -> None:
    def med(r, key):
        return r[key]["median"] if isinstance(r.get(key), dict) else r.get(key)

    s = out["solve_42"]
    print("\n### §4.2: solves of one plan (n_starts=1, cached structures, cold IPOPT), medians\n")
    print("| mode | status | solves | plan_path CPU | iterations | pairs held | rounds | SciPy SLSQP-FD / this |")
    print("|---|---|---|---|---|---|---|---|")
    if "error" in s:
        print(f"| error: {s['error'][:100]} | | | | | | | |")
    else:
        sp = s["scipy"]
        for mode in ("uniform", "adaptive", "adaptive + sqp_rounds"):
            r = s[mode]
            ratio = (sp["time_s"]["median"] / r["solve_s"]["median"]) if not sp.get("timed_out") and r["solve_s"]["median"] else None
            print(f"| {mode} | {r['status']} | {ms(r['solve_s']['median'])} | {ms(med(r, 'plan_cpu_s'))} | "
                  f"{r['iterations']} | {r['pairs']} | "
                  f"{r['rounds'] or '-'} | {'-' if ratio is None else f'{ratio:.2f}x'} |")
        print(f"\nSciPy SLSQP-FD on the uniform NLP: {ms(sp['time_s']['median'])} "
              f"({'timed out' if sp.get('timed_out') else sp.get('message')}).")
    print("\n### Plan stage (plan_path, caches cleared: derivation included), one process per case\n")
    print("| scene | mode | status | plan stage | CPU | solves | build | dense checks | rounds | pairs held |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for row in out["plan"]:
        for mode in ("uniform", "adaptive"):
            r = row[mode]
            if "error" in r:
                print(f"| {row['label']} | {mode} | error: {r['error'][:80]} | | | | | | | |")
                continue
            status = r["status"] if r["status"] == "success" else f"{r['status']}: {r['message'][:90]}"
            print(f"| {row['label']} | {mode} | {status} | {sec(med(r, 'wall_s'))} | {sec(med(r, 'cpu_s'))} | "
                  f"{sec(med(r, 'solve_s'))} | "
                  f"{sec(med(r, 'build_s'))} | {sec(med(r, 'check_s'))} | {r['rounds'] or '-'} | {r['pairs']} |")
    print("\n### `vsplan solve --no-figures` (fresh interpreter, each scene's own planner settings)\n")
    print_cli(out["cli"], heading=False)
    print("\n### Scaling from the first detour guess (no straight-line shortcut; caches cleared)\n")
    print("| sweep | spheres | N / dense samples | mode | status | dense check | plan stage | CPU | solves | build | checks | pairs held | rounds |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in out["scale"]:
        if "error" in r:
            print(f"| {r.get('sweep')} | | | {r.get('spec', {}).get('mode')} | error: {r['error'][:80]} | | | | | | | | |")
            continue
        pairs = r["pairs"] if r["mode"] == "adaptive" else r["collocation_final"] * r["rows_per_point"]
        r["pairs_used"] = pairs
        print(f"| {r['sweep']} | {r['spheres']} | {r['collocation']} / {r['dense_samples']} | {r['mode']} | "
              f"{r['status']} | {'holds' if r['dense_ok'] else 'fails'} | {sec(r['wall_s'])} | {sec(r['cpu_s'])} | {sec(r['solve_s'])} | "
              f"{sec(r['build_s'])} | {sec(r['check_s'])} | {pairs} | {r['rounds'] or '-'} |")
    print("\nFitted exponents k (quantity ~ x^k, least squares in log-log):\n")
    for sweep, key in (("spheres", "spheres"), ("N", "collocation")):
        for mode in ("uniform", "adaptive"):
            sel = [r for r in out["scale"] if r.get("sweep") == sweep and r.get("mode") == mode and "error" not in r]
            if len(sel) < 2:
                continue
            xs = [r[key] for r in sel]
            print(f"- {mode} vs {key}: pairs held {fit_exponent(xs, [r['pairs_used'] for r in sel]) or 0:.2f}, "
                  f"plan stage {fit_exponent(xs, [r['wall_s'] for r in sel]) or 0:.2f}, "
                  f"solves {fit_exponent(xs, [max(r['solve_s'], 1e-4) for r in sel]) or 0:.2f}")
    print(f"\nload average at the end {out['load_end'][0]:.2f}")


def print_transcription(rows: list) -> None:
    print("\n## Plan stage, adaptive vs uniform transcription (plan_path wall time, medians)\n")
    print("| scene | mode | status | plan stage | solves | build | dense checks | rounds | pairs held | objective |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        for mode in ("adaptive", "uniform"):
            r = row[mode]
            if "error" in r:
                print(f"| {row['label']} | {mode} | error: {r['error'][:60]} | | | | | | | |")
                continue
            print(f"| {row['label']} | {mode} | {r['status']} | {sec(r['wall_s']['median'])} | "
                  f"{sec(r['solve_s']['median'])} | {sec(r['build_s']['median'])} | "
                  f"{sec(r['check_s']['median'])} | {r['rounds'] or '-'} | {r['pairs']} | "
                  f"{r['objective']:.6g} |")


def _with_mode(scene, mode: str, **planner):
    from dataclasses import replace

    return replace(scene, planner=replace(scene.planner, transcription=mode, **planner))


def case_goal_solve(spec: dict) -> dict:
    """Issue #16: the solves of plan_path(n_starts=1) (cached structures, cold IPOPT: no warm
    start) with each transcription (adaptive also with planner.sqp_rounds), and SciPy SLSQP-FD
    on the uniform NLP, in one process."""
    from vsplan import planner as pl

    scene = load_scene(spec["scene"])
    out = {"scene": scene.name}
    for label, mode, sqp in (("uniform", "uniform", False), ("adaptive", "adaptive", False),
                             ("adaptive + sqp_rounds", "adaptive", True)):
        problem = pl.problem_from_scenario(_with_mode(scene, mode, sqp_rounds=sqp),
                                           scene.initial, scene.desired)
        with _Silenced():
            pl.plan_path(problem, n_starts=1)  # caches: structures and derivatives
        plans, cpus = [], []
        for _ in range(spec["repeats"]):
            with _Silenced(), Timer() as t:
                plans.append(pl.plan_path(problem, n_starts=1))
            cpus.append(t.cpu)
        p = plans[-1]
        out[label] = {"solve_s": stats([q.solve_time_s for q in plans]), "status": p.status,
                     "plan_cpu_s": stats(cpus),
                     "objective": p.objective, "iterations": p.iterations,
                     "pairs": p.transcription.get("pairs"), "rounds": p.transcription.get("rounds")}
    problem = pl.problem_from_scenario(_with_mode(scene, "uniform"), scene.initial, scene.desired)
    out["scipy"] = scipy_slsqp(problem, {"repeats": spec["repeats"], "budget_s": 60.0})
    return out


def case_goal_scale(spec: dict) -> dict:
    """Issue #16 scaling: one plan (caches cleared, so derivation included) from the planner's
    first detour guess, never returning the straight line, with one transcription: times,
    pairs held, whether the dense check holds."""
    import numpy as np

    from vsplan import planner as pl

    scene = _with_mode(load_scene(spec["scene"]), spec["mode"],
                       dense_samples=int(spec.get("dense_samples", 2001)))
    problem = pl.problem_from_scenario(scene, scene.initial, scene.desired)
    guesses = pl.initial_guesses
    pl.initial_guesses = lambda st, values, n, orbit=False: [guesses(st, values, 2)[-1]]
    _clear_planner_caches()
    with _Silenced(), Timer() as t:
        plan = pl.plan_path(problem, n_starts=1, straight_line=False)
    tr = plan.transcription
    return {"scene": scene.name, "spheres": len(scene.target.spheres), "mode": spec["mode"],
            "collocation": scene.planner.collocation, "dense_samples": scene.planner.dense_samples,
            "rows_per_point": len(plan.margins), "status": plan.status, "wall_s": t.wall,
            "cpu_s": t.cpu, "solve_s": plan.solve_time_s, "build_s": plan.build_time_s,
            "check_s": plan.dense_check_time_s, "pairs": tr.get("pairs"),
            "rounds": tr.get("rounds"), "collocation_final": plan.collocation,
            "dense_ok": bool(plan.dense_check and plan.dense_check.satisfied),
            "objective": plan.objective, "iterations": int(np.sum(plan.iterations))}


def case_assembly(spec: dict) -> dict:
    """CPU seconds of the NLP's parts, cold caches: margin model, per-point derivation, the
    uniform build, one solver creation (median of 3), one 2001-sample dense check (median of 3)."""
    import gc
    from dataclasses import replace

    import numpy as np

    from vsplan import planner as pl

    scene = load_scene(spec["scene"])
    problem = pl.problem_from_scenario(scene, scene.initial, scene.desired)
    st = pl._structure(problem)

    def cpu(f):
        t = time.process_time()
        out = f()
        return out, time.process_time() - t

    mm, t_model = cpu(lambda: pl.margin_model(st))
    _, t_derive = cpu(lambda: pl._point_functions(st))
    built, t_build = cpu(lambda: pl.build(st))
    t_solver = []
    for _ in range(3):
        s, t = cpu(built.solver)
        t_solver.append(t)
        del s
        gc.collect()
    pvec = mm.params.pack(pl._param_values(problem, st))
    w = np.linspace(0, 1, 2001)
    t_check = [cpu(lambda: pl.evaluate_margins(mm, pvec, np.zeros(st.shape.size), w))[1] for _ in range(3)]
    return {"scene": scene.name, "rows": len(mm.rows), "model_s": t_model, "derive_s": t_derive,
            "build_s": t_build, "solver_s": float(np.median(t_solver)),
            "check_s": float(np.median(t_check))}


def print_assembly(rows: list) -> None:
    print("\n## NLP assembly, CPU time of each part (cold caches)\n")
    print("| scene | rows | margin model | derivation | uniform build | solver creation | dense check (2001) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| error: {r['error'][:80]} | | | | | | |")
            continue
        print(f"| {r['scene']} | {r['rows']} | {ms(r['model_s'])} | {ms(r['derive_s'])} | {ms(r['build_s'])} | "
              f"{1e3 * r['solver_s']:.1f} | {1e3 * r['check_s']:.1f} |")
    print("\n(milliseconds)")


CASES = {"assembly": case_assembly, "goal_solve": case_goal_solve, "goal_scale": case_goal_scale, "planner": case_planner, "scipy": case_scipy, "scaling": case_scaling, "sim": case_sim,
         "options": case_options, "transcription": case_transcription}


def child_main(kind: str, spec_json: str) -> None:
    spec = json.loads(spec_json)
    cap = spec.get("mem_cap_gb")
    if cap:  # a case that would need more fails (MemoryError / bad_alloc) instead of swapping the box
        resource.setrlimit(resource.RLIMIT_AS, (int(cap * (1 << 30)), int(cap * (1 << 30))))
    try:
        result = CASES[kind](spec)
    except Exception as exc:  # report, do not hide: the parent records the error
        import traceback

        result = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()[-2000:]}
    sys.stdout.write(MARK + json.dumps(result, default=float) + "\n")
    sys.stdout.flush()


# --- parent: running cases ---------------------------------------------------------------------

MEM_CAP_GB = 8.0


def run_case(kind: str, spec: dict, timeout: float, env: dict | None = None) -> dict:
    """Run one case in a fresh interpreter with a wall-clock limit; its JSON result or an error."""
    spec = {"mem_cap_gb": MEM_CAP_GB, **spec}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", kind, json.dumps(spec)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=str(ROOT),
                              env={**os.environ, **(env or {})})
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s", "spec": spec}
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(MARK):
            res = json.loads(line[len(MARK):])
            res["case_wall_s"] = time.perf_counter() - t0
            return res
    return {"error": f"no result (exit {proc.returncode}, memory cap {spec['mem_cap_gb']} GB): "
                     f"{proc.stderr[-1500:]}", "spec": spec}


STAGE_LINE = re.compile(r"^(\w+)\s+(\d+\.\d+) s\s")  # `vsplan solve`'s progress lines


def cli_wall(file: str, repeats: int, timeout: float) -> dict:
    """`vsplan solve FILE -o TMP --no-figures` wall time in a fresh interpreter (imports
    included), with the time of each stage from its progress lines (write and report too,
    which result.json cannot hold) and what is left outside them (interpreter start, imports,
    argument parsing, exit). Timed runs have their bytecode cached, as an installed vsplan
    does (a private pycache prefix, after one untimed run); one more run without bytecode
    (every vsplan module compiled, PYTHONDONTWRITEBYTECODE=1 without a cache) is reported
    beside them."""
    help_text = subprocess.run([sys.executable, "-m", "vsplan", "solve", "--help"], capture_output=True,
                               text=True, cwd=str(ROOT)).stdout
    extra = ["--no-figures"] if "--no-figures" in help_text else []
    pycache = tempfile.mkdtemp(prefix="vsplan-bench-pycache-")
    cached = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    cached["PYTHONPYCACHEPREFIX"] = pycache
    uncached = {k: v for k, v in os.environ.items() if k != "PYTHONPYCACHEPREFIX"}
    uncached["PYTHONDONTWRITEBYTECODE"] = "1"

    def run(env) -> dict:
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, "-m", "vsplan", "solve", str(SCENES / file), "-o", tmp, *extra]
            t0 = time.perf_counter()
            try:
                proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                                      cwd=str(ROOT), env=env)
            except subprocess.TimeoutExpired:
                return {"code": None, "wall": float("nan"), "stages": {}, "status": "timeout"}
            wall = time.perf_counter() - t0
            stages = {}
            for line in proc.stdout.splitlines():
                m = STAGE_LINE.match(line)
                if m:
                    stages[m.group(1)] = float(m.group(2))
            res = Path(tmp) / "result.json"
            status = json.loads(res.read_text()).get("status") if res.exists() else None
            return {"code": proc.returncode, "wall": wall, "stages": stages, "status": status}

    run(cached)  # writes the bytecode (of numpy, CasADi, ... too: the prefix holds it all)
    runs = [run(cached) for _ in range(repeats)]
    cold = run(uncached)
    import_s = subprocess.run([sys.executable, "-c", "import time; t=time.perf_counter(); "
                               "import vsplan.cli, vsplan.pipeline; print(time.perf_counter()-t)"],
                              capture_output=True, text=True, cwd=str(ROOT), env=cached).stdout.strip()
    shutil.rmtree(pycache, ignore_errors=True)
    walls = [r["wall"] for r in runs]
    mid = sorted(runs, key=lambda r: r["wall"])[len(runs) // 2]  # the median run's stages
    # `write` is timed around the figures and the report stages too: counted once
    inside = sum(v for k, v in mid["stages"].items() if k not in ("figures", "report"))
    return {"file": file, "args": extra, "wall_s": stats(walls), "exit_codes": [r["code"] for r in runs],
            "status": mid["status"], "timings": mid["stages"],
            "outside_stages_s": mid["wall"] - inside,
            "wall_without_bytecode_s": cold["wall"], "import_s": float(import_s) if import_s else None,
            "load": os.getloadavg()}


def fit_exponent(xs, ys) -> float | None:
    """Least-squares slope of log y against log x (y ~ x^k)."""
    pts = [(math.log(x), math.log(y)) for x, y in zip(xs, ys) if x and y and x > 0 and y > 0]
    if len(pts) < 2:
        return None
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    return sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx if sxx > 0 else None


# --- printing ----------------------------------------------------------------------------------

def ms(x) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{1e3 * x:.0f}"


def sec(x) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.2f}"


def print_planner(rows: list) -> None:
    print("\n## Planner: paper and generated scenes (single start, cached structure)\n")
    print("| scene | solver | vars | cons | build first s | cached us | solve ms median [min, max] (n) "
          "| plan_path ms | iters | status | SciPy / this |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        sp = r.get("scipy", {})
        sp_med = sp.get("time_s", {}).get("median")
        for solver, s in r["solvers"].items():
            if "error" in s:
                print(f"| {r['label']} | {solver} | error: {s['error'][:150]} |")
                continue
            med = s["solve_s"]["median"]
            ratio = (f"{'> ' if sp.get('timed_out') else ''}{sp_med / med:.1f}x" if sp_med and med else "-")
            iters = s["iterations"]
            print(f"| {s['scene']} | {solver} | {s['n_x']} | {s['n_g']} | {s['build_first_s']:.2f} | "
                  f"{1e6 * s['build_cached_s']:.0f} | {ms(med)} [{ms(s['solve_s']['min'])}, "
                  f"{ms(s['solve_s']['max'])}] ({s['solve_s']['n']}) | {ms(s['plan_wall_s']['median'])} | "
                  f"{iters[0] if iters else '-'} | {','.join(s['status']) or s.get('first_status')} "
                  f"(N={','.join(map(str, s.get('collocation_final', []))) or s.get('first_collocation')}) | {ratio} |")
            if "replan_solve_s" in s:
                rs, it = s["replan_solve_s"], s["replan_iterations"]
                print(f"| {s['scene']} | {solver}, warm re-plan (goal moved 1 %) | | | | | {ms(rs['median'])} "
                      f"[{ms(rs['min'])}, {ms(rs['max'])}] ({rs['n']}) | {ms(s['replan_wall_s']['median'])} | "
                      f"{it[0] if it else '-'} | {s['replan_status']} (warm start "
                      f"{'kept' if s['replan_warm'] else 'failed: route search'}) | |")
        if "error" in sp:
            print(f"| {r['label']} | SciPy SLSQP (FD) | error: {sp['error'][:150]} |")
        elif sp:
            t = sp.get("time_s", {})
            state = ("timeout" if sp.get("timed_out") else
                     f"{'feasible' if sp.get('feasible') else 'infeasible'}, f={sp.get('objective', float('nan')):.4g}")
            print(f"| {r['label']} | SciPy SLSQP (FD) | | | | | {ms(t.get('median'))} [{ms(t.get('min'))}, "
                  f"{ms(t.get('max'))}] ({t.get('n')}) | | "
                  f"{sp['iterations'][0] if sp.get('iterations') else '-'} | {state} | 1 |")


def print_scaling(rows: list, fits: dict) -> None:
    print("\n## Scaling (single start; peak RSS of the case's own process)\n")
    print("| sweep | spheres | N | solver | vars | cons | build s | solve s median | from | iters | status "
          "| peak RSS MB | RSS after build - base MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            sc = r.get("spec", {}).get("scene", {})
            n = len(sc["data"]["target"]["spheres"]) if "data" in sc else 3
            print(f"| {r.get('sweep')} | {n} | {sc.get('collocation')} | {r.get('spec', {}).get('solver')} "
                  f"| | | | | | | error: {r['error'][:160]} | | |")
            continue
        print(f"| {r['sweep']} | {r['spheres']} | {r['collocation']} | {r['solver']} | {r['n_x']} | {r['n_g']} "
              f"| {r['build_s']:.2f} | {sec(r['solve_s']['median'])} | {r.get('start', '-')} | {r['iterations'][0] if r['iterations'] else '-'} "
              f"| {','.join(r['status'])} | {r['peak_rss_mb']:.0f} | {r['rss_after_build_mb'] - r['base_rss_mb']:.0f} |")
    print("\nFitted exponents k (quantity ~ x^k, least squares in log-log):\n")
    for key, v in fits.items():
        print(f"- {key}: " + ", ".join(f"{q} {'-' if k is None else f'{k:.2f}'}" for q, k in v.items()))


def print_sim(r: dict) -> None:
    print("\n## Closed-loop simulator (servo.track_plan, three spheres, analytic noisy measurement)\n")
    if "error" in r:
        print(f"error: {r['error']}")
        return
    print("| path | steps | steps/s wall median [min, max] | steps/s CPU median |")
    print("|---|---|---|---|")
    for label in ("fast", "formula", "baseline_fast"):
        if label in r:
            s = r[label]
            w = s["steps_per_s_wall"]
            c = s.get("steps_per_s_cpu", {}).get("median")
            print(f"| {label} | {s['steps']} | {w['median']:.0f} [{w['min']:.0f}, {w['max']:.0f}] | "
                  f"{'-' if c is None else f'{c:.0f}'} |")


def print_cli(rows: list, heading: bool = True) -> None:
    if heading:
        print("\n## `vsplan solve` end to end (fresh interpreter, imports included)\n")
    print("| scene | args | wall s median [min, max] (n) | exit | status | stages s (median run; "
          "write includes report) | "
          "outside the stages s | import s | wall without bytecode s | load |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        w = r["wall_s"]
        stages = ", ".join(f"{k} {v:.2f}" for k, v in r.get("timings", {}).items() if isinstance(v, (int, float)))
        print(f"| {r['file']} | {' '.join(r['args']) or '-'} | {sec(w['median'])} [{sec(w['min'])}, {sec(w['max'])}] "
              f"({w['n']}) | {r['exit_codes']} | {r['status']} | {stages} | {sec(r.get('outside_stages_s'))} | "
              f"{sec(r['import_s'])} | {sec(r.get('wall_without_bytecode_s'))} | "
              f"{r.get('load', [float('nan')])[0]:.2f} |")


def print_options(rows: list) -> None:
    for r in rows:
        print(f"\n## IPOPT options on {r.get('scene')} ({r.get('n_x')} vars, {r.get('n_g')} cons)\n")
        if "error" in r:
            print(f"error: {r['error']}")
            continue
        print("| options | iters | wall ms median | CPU ms median | f evals ms | objective | status |")
        print("|---|---|---|---|---|---|---|")
        for o in r["rows"]:
            print(f"| {o['name']} | {o['iterations']} | {ms(o['wall_s']['median'])} | {ms(o['cpu_s']['median'])} "
                  f"| {ms(o['function_eval_s'])} | {o['objective']:.6g} | {o['status']} |")
        if "omp1" in r:
            o = r["omp1"]
            print(f"| same, OMP_NUM_THREADS=1 | {o['iterations']} | {ms(o['wall_s']['median'])} | "
                  f"{ms(o['cpu_s']['median'])} | {ms(o['function_eval_s'])} | {o['objective']:.6g} | {o['status']} |")


# --- main --------------------------------------------------------------------------------------

def machine() -> dict:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import casadi
    import numpy
    import scipy

    return {"nproc": os.cpu_count(), "cpu": model, "load_avg_start": os.getloadavg(),
            "python": platform.python_version(), "casadi": casadi.__version__,
            "numpy": numpy.__version__, "scipy": scipy.__version__, "platform": platform.platform()}


def main(argv=None) -> int:
    global MEM_CAP_GB
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and smaller sweeps (~10-25 min)")
    ap.add_argument("--json", metavar="PATH", help="write all results as JSON to PATH")
    ap.add_argument("--sections", default=",".join(SECTIONS),
                    help=f"comma-separated subset of {','.join(SECTIONS)}")
    ap.add_argument("--repeats", type=int, default=None, help="solve repeats per case (default 7, quick 5)")
    ap.add_argument("--cli-repeats", type=int, default=None,
                    help="timed `vsplan solve` runs per paper scene (default 3, quick 1)")
    ap.add_argument("--mem-cap-gb", type=float, default=MEM_CAP_GB,
                    help=f"address-space limit of each case's process (default {MEM_CAP_GB:g} GB)")
    ap.add_argument("--child", nargs=2, metavar=("KIND", "SPEC"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child_main(*args.child)
        return 0
    MEM_CAP_GB = args.mem_cap_gb
    sections = [s for s in args.sections.split(",") if s]
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        ap.error(f"unknown sections {sorted(unknown)}; choose from {SECTIONS}")
    quick = args.quick
    reps = args.repeats or (5 if quick else 7)
    cli_n = args.cli_repeats or (1 if quick else 3)
    limit = 240.0 if quick else 600.0
    results = {"machine": machine(), "quick": quick, "repeats": reps, "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    print(f"# vsplan benchmark ({'quick' if quick else 'full'}), {results['started']}")
    m = results["machine"]
    print(f"machine: {m['nproc']} cores, {m['cpu']}, load average at start {m['load_avg_start']}, "
          f"python {m['python']}, casadi {m['casadi']}, numpy {m['numpy']}, scipy {m['scipy']}")

    if "transcription" in sections:
        rows = []
        for label, spec in PLAN_SCENES:
            row = {"label": label}
            for mode in ("adaptive", "uniform"):
                print(f"... transcription {label} {mode}", file=sys.stderr, flush=True)
                row[mode] = run_case("transcription", {**spec, "mode": mode, "repeats": 1 if quick else 3},
                                     limit)
            rows.append(row)
        results["transcription"] = rows
        print_transcription(rows)

    if "goals" in sections:
        results["goals"] = goals_section(quick, reps, limit, cli_n)

    if "assembly" in sections:
        print(f"load average at start {os.getloadavg()[0]:.2f}", flush=True)
        rows = [run_case("assembly", {"scene": sc}, limit) for sc in
                ({"file": PAPER["three_spheres"]}, {"file": PAPER["sphere_points_obstacle"]}, {"spheres": 24})]
        results["assembly"] = rows
        print_assembly(rows)
        print(f"load average at the end {os.getloadavg()[0]:.2f}")

    if "planner" in sections:
        scenes = [("paper three spheres", {"file": PAPER["three_spheres"]}),
                  ("paper sphere+points+box", {"file": PAPER["sphere_points_obstacle"]}),
                  ("generated 3s-0p-1o seed 1", {"generate": [3, 0, 1, 1]})]
        if not quick:
            scenes += [("generated 4s-2p-2o seed 2", {"generate": [4, 2, 2, 2]}),
                       ("generated 6s-0p-0o seed 3", {"generate": [6, 0, 0, 3]})]
        rows = []
        for label, sc in scenes:
            row = {"label": label, "solvers": {}}
            for solver in ("ipopt", "sqpmethod"):
                print(f"... planner {label} {solver}", file=sys.stderr, flush=True)
                row["solvers"][solver] = run_case("planner", {"scene": sc, "solver": solver, "repeats": reps,
                                                              "budget_s": 60.0 if quick else 120.0},
                                                  min(limit, 180.0 if quick else 300.0))
            print(f"... planner {label} SciPy SLSQP", file=sys.stderr, flush=True)
            row["scipy"] = run_case("scipy", {"scene": sc, "repeats": 3 if quick else 5,
                                              "budget_s": 60.0 if quick else 120.0}, limit)
            rows.append(row)
        results["planner"] = rows
        print_planner(rows)

    if "scaling" in sections:
        Ns = [25, 50, 100] if quick else [25, 50, 100, 200, 400]
        ns = [3, 6, 12, 24]
        s_reps = 1 if quick else 3
        rows = []
        data = {}
        for n in ns:
            print(f"... placing {n} spheres", file=sys.stderr, flush=True)
            data[n] = sphere_scene_data(n)
        cases = [("N", {"file": PAPER["three_spheres"], "collocation": N}, ("ipopt", "sqpmethod")) for N in Ns]
        cases += [("spheres", {"data": data[n], "collocation": 50}, ("ipopt", "sqpmethod")) for n in ns]
        cases += [("goal: 24 spheres, N=200", {"data": data[24], "collocation": 200}, ("ipopt", "sqpmethod"))]
        for sweep, sc, solvers in cases:
            # One NLP at this N (no dense-check refinement to 2N, 4N, ...), time-bounded.
            sc = {**sc, "max_cpu_time": 60.0 if quick else 120.0, "max_refinements": 0}
            for solver in solvers:
                print(f"... scaling {sweep} N={sc['collocation']} "
                      f"{len(sc['data']['target']['spheres']) if 'data' in sc else 3} spheres {solver}",
                      file=sys.stderr, flush=True)
                r = run_case("scaling", {"scene": sc, "solver": solver, "repeats": s_reps, "budget_s": 60.0},
                             limit)
                r["sweep"] = sweep
                rows.append(r)
        fits = {}
        for sweep, xkey in (("N", "collocation"), ("spheres", "spheres")):
            for solver in ("ipopt", "sqpmethod"):
                sel = [r for r in rows if r.get("sweep") == sweep and r.get("solver") == solver and "error" not in r]
                if len(sel) < 2:
                    continue
                xs = [r[xkey] for r in sel]
                fits[f"{solver} vs {xkey}"] = {
                    "solve time": fit_exponent(xs, [r["solve_s"]["median"] for r in sel]),
                    "build time": fit_exponent(xs, [r["build_s"] for r in sel]),
                    "memory (RSS after build - base)": fit_exponent(
                        xs, [max(r["rss_after_build_mb"] - r["base_rss_mb"], 1e-3) for r in sel]),
                    "constraints": fit_exponent(xs, [r["n_g"] for r in sel]),
                }
                fits[f"{solver} solve time vs constraints ({sweep} sweep)"] = {
                    "solve time": fit_exponent([r["n_g"] for r in sel], [r["solve_s"]["median"] for r in sel])}
        results["scaling"] = {"rows": rows, "fits": fits}
        print_scaling(rows, fits)

    if "sim" in sections:
        print("... sim", file=sys.stderr, flush=True)
        r = run_case("sim", {"scene": {"file": PAPER["three_spheres"]}, "repeats": 3 if quick else 5,
                             "formula_repeats": 1 if quick else 2}, limit)
        results["sim"] = r
        print_sim(r)

    if "cli" in sections:
        rows = []
        for name, f in PAPER.items():
            print(f"... cli {f}", file=sys.stderr, flush=True)
            rows.append(cli_wall(f, cli_n, limit))
        results["cli"] = rows
        print_cli(rows)

    if "options" in sections:
        rows = []
        files = [PAPER["three_spheres"]] if quick else list(PAPER.values())
        for f in files:
            print(f"... options {f}", file=sys.stderr, flush=True)
            spec = {"scene": {"file": f}, "repeats": 1 if quick else 3}
            r = run_case("options", spec, limit)
            # One thread for OpenMP/BLAS (docs/design.md §7 measured 25-35 % faster): the baseline row.
            r1 = run_case("options", {**spec, "only_baseline": True}, limit, env={"OMP_NUM_THREADS": "1"})
            if "rows" in r1 and r1["rows"]:
                r["omp1"] = r1["rows"][0]
            rows.append(r)
        results["options"] = rows
        print_options(rows)

    results["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    results["load_avg_end"] = os.getloadavg()
    print(f"\nload average at the end: {results['load_avg_end']}")
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(results, indent=1, default=float))
        tmp.replace(path)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
