"""The whole job as one function: validate -> estimate -> plan -> track -> baseline -> write.

``solve(scenario, out_dir, seed, progress)`` is what `vsplan solve` runs; each stage is also a
public function that takes the previous stage's output (``validate``, ``estimate``,
``plan_path``, ``goal``, ``track``, ``baseline``), so a Python user can stop, inspect or
replace any of them. Each stage draws from its own random stream derived from ``seed``, so
every stage is reproducible on its own.

Status: ``estimation_failed``, ``infeasible`` / ``plan_failed``, ``tracking_failed``, else
``success``; the baseline never changes it. An unexpected exception inside a stage is recorded
(``errors``) as that stage's failure, so a job always ends with a result.json that says what
happened; only invalid input raises (``scenario.ScenarioError``).
Data flow, streams and status rules: docs/design.md §1, §13; files: docs/design.md §5.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np

from .geometry import camera_from_parent
from .results import Result, file_sha256, write_result
from .scenario import Scenario, ScenarioError, load_scenario, validate_scenario

TRACKING_STREAM, BASELINE_STREAM, GOAL_STREAM = 1, 2, 3


def _stream(seed: int, k: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), k])


# --- stages ------------------------------------------------------------------------------------

def validate(scenario) -> tuple[Scenario, dict]:
    """Load (a path) or check (a Scenario) and return it with {file, sha256}; ScenarioError."""
    if isinstance(scenario, Scenario):
        validate_scenario(scenario)
        src = scenario.source or None
        return scenario, {"file": src, "sha256": file_sha256(src) if src else None}
    path = str(scenario)
    digest = file_sha256(path)  # of the bytes that are about to be loaded
    return load_scenario(path), {"file": path, "sha256": digest}


def estimate(scenario: Scenario, seed: int | None = None):
    """Simulate both images and estimate F* in F° (estimation.estimate_relative_pose)."""
    from .estimation import estimate_relative_pose

    return estimate_relative_pose(scenario, scenario.seed if seed is None else int(seed))


def believed_scenario(scenario: Scenario, est) -> Scenario:
    """The scenario with K_estimated := est.K (the refined K of estimation.intrinsics: refine).

    Planning (FOV margins in px, the frame the obstacles are placed in) and the servo's feature
    normalisation then use what the estimate believes; unchanged when K was kept fixed.
    """
    from dataclasses import replace

    K = getattr(est, "K", None)
    if K is None or np.array_equal(K, scenario.camera.K_estimated):
        return scenario
    return replace(scenario, camera=replace(scenario.camera, K_estimated=np.array(K, float)))


def plan_path(scenario: Scenario, est):
    """Plan in the estimated F° towards the estimated F*, with the estimate's K (planner)."""
    from .planner import plan_scenario

    return plan_scenario(believed_scenario(scenario, est), initial=est.initial,
                         desired=est.desired)


def goal(scenario: Scenario, est, seed: int | None = None):
    """The goal image (servo.GoalImage): s*, the mean of control.desired_frames images at F*
    (the estimation's image first), and its noise per feature."""
    from .servo import desired_image

    seed = scenario.seed if seed is None else int(seed)
    return desired_image(scenario, est.s_desired, scenario.control.desired_frames,
                         _stream(seed, GOAL_STREAM), estimate=(est.initial, est.desired))


def track(scenario: Scenario, plan, s_star, seed: int | None = None, **options):
    """Follow the plan with closed-loop IBVS, then regulate to s* (servo.track_plan)."""
    from .servo import track_plan

    seed = scenario.seed if seed is None else int(seed)
    return track_plan(scenario, plan, s_star, _stream(seed, TRACKING_STREAM), **options)


def baseline(scenario: Scenario, est, s_star, seed: int | None = None):
    """Plain IBVS from F° to s*, L^ with the entity depths at the estimated F* (servo.plain_ibvs)."""
    from .servo import plain_ibvs

    seed = scenario.seed if seed is None else int(seed)
    depths = camera_from_parent(est.desired, scenario.target.centers)[:, 2]
    return plain_ibvs(scenario, s_star, depths, _stream(seed, BASELINE_STREAM))


def tracking_status(run) -> tuple[str, str]:
    """('success' | 'tracking_failed', reason) of a tracking Execution."""
    from .servo import describe_event

    if not run.success:
        return "tracking_failed", run.reason
    if run.violations:
        n = len(run.violations)
        return "tracking_failed", (f"the executed trajectory violates {n} constraint"
                                   f"{'s' if n > 1 else ''} of the true scene, first "
                                   + describe_event(run.violations[0]))
    return "success", run.reason


# --- progress lines ------------------------------------------------------------------------------

def _estimate_line(est, units: str) -> str:
    from .estimation import intrinsics_line

    tail = f"; intrinsics {intrinsics_line(est.intrinsics)}" if est.intrinsics else ""
    if not est.converged:
        return f"NOT converged: {est.reason}{tail}"
    return (f"converged; F* in F° off by {est.rotation_error_deg:.3g} deg, "
            f"{est.translation_error:.3g} {units}; residual {est.residual_px:.3g} px{tail}")


def _plan_line(plan) -> str:
    head = f"{plan.status}: {plan.message}"
    if not plan.success:
        return head
    mm = ", ".join(f"{k} {v:.3g}" for k, v in plan.min_margin.items())
    return f"{head} ({plan.solver}, {plan.iterations} iterations; min margins {mm})"


def _goal_line(g) -> str:
    line = f"s* = mean of {g.frames} images at F*"
    if g.pose_std is not None:
        line += (f"; it fixes F* to {g.pose_std[0]:.3g} (1 sigma, length) and "
                 f"{g.pose_std[1]:.3g} deg")
    return line


def _run_line(run) -> str:
    rel, basis = run.relative_translation_error()
    nv = len(run.violations)
    tail = "no violation" if nv == 0 else f"{nv} violation{'s' if nv > 1 else ''}: " + ", ".join(
        v["constraint"] for v in run.violations[:3])
    return (f"{run.reason}; final error {100 * rel:.3g} % (of the {basis}) / "
            f"{run.final_rotation_error_deg:.3g} deg"
            f"; {tail}")


# --- the chain -----------------------------------------------------------------------------------

def solve(scenario, out_dir=None, seed: int | None = None,
          progress: Callable[[str], None] | None = print, *, stop_after: str = "baseline",
          figures: str | None = None, animate: bool = False, report: bool = False) -> Result:
    """Run the whole job on a scenario (path or Scenario); write OUT if out_dir is given.

    seed: None for the scenario's seed. progress: called with one line per stage (None for
    silence). stop_after: 'plan' runs estimation and planning only (`vsplan plan`).
    figures: None, or png | pdf | svg to draw OUT/figures/ from the written files
    (vsplan.plots.write_figures; animate adds the GIFs); figures of an earlier run in OUT are
    removed either way. report: also write OUT/report.html (vsplan.report; an earlier one is
    removed either way). A plotting error is printed, never changes the result.
    Returns the Result (also when the job failed); raises ScenarioError for invalid input.
    """
    if stop_after not in ("plan", "baseline"):
        raise ValueError(f"stop_after must be 'plan' or 'baseline', got {stop_after!r}")
    say = progress or (lambda line: None)
    timings: dict = {}
    errors: dict = {}
    t_all = time.perf_counter()

    def stage(name, fn, describe):
        t0 = time.perf_counter()
        try:
            out = fn()
        except ScenarioError:
            raise
        except Exception as exc:  # recorded in result.json, never a traceback (docs/design.md §5)
            timings[f"{name}_s"] = time.perf_counter() - t0
            errors[name] = f"{type(exc).__name__}: {exc}"
            say(f"{name:<9}{timings[f'{name}_s']:8.2f} s  error: {errors[name]}")
            return None
        timings[f"{name}_s"] = time.perf_counter() - t0
        say(f"{name:<9}{timings[f'{name}_s']:8.2f} s  {describe(out)}")
        return out

    t0 = time.perf_counter()
    sc, info = validate(scenario)
    timings["validate_s"] = time.perf_counter() - t0
    say(f"{'validate':<9}{timings['validate_s']:8.2f} s  {sc.name}: {sc.summary()}")
    seed = sc.seed if seed is None else int(seed)
    command = "plan" if stop_after == "plan" else "solve"
    parts: dict = {}

    est = stage("estimate", lambda: estimate(sc, seed), lambda e: _estimate_line(e, sc.units))
    parts["estimate"] = est
    down = sc if est is None else believed_scenario(sc, est)  # every later stage believes est.K
    if est is None or not est.converged:
        status = "estimation_failed"
        reason = (f"estimation: {est.reason}" if est is not None
                  else f"estimation raised {errors['estimate']}")
    else:
        plan = stage("plan", lambda: plan_path(down, est), _plan_line)
        parts["plan"] = plan
        if plan is None:
            status, reason = "plan_failed", f"planning raised {errors['plan']}"
        elif not plan.success:
            status, reason = plan.status, plan.message
        else:
            status, reason = "success", plan.message
        if sc.robot is not None and plan is not None and plan.success:
            from .arm import check_plan, verdict_line

            # a reported check of the free-camera plan; it changes neither the plan nor the status
            parts["robot"] = stage("robot", lambda: check_plan(sc, plan), verdict_line)
        if stop_after == "baseline":
            s_star = stage("goal", lambda: goal(down, est, seed), _goal_line)
            parts["s_desired"] = s_star
            if s_star is None:
                status, reason = "tracking_failed", f"measuring s* raised {errors['goal']}"
            elif plan is not None and plan.success:
                run = stage("track", lambda: track(down, plan, s_star, seed), _run_line)
                parts["tracking"] = run
                if run is None:
                    status, reason = "tracking_failed", f"tracking raised {errors['track']}"
                else:
                    status, reason = tracking_status(run)
            if s_star is not None:
                parts["baseline"] = stage("baseline", lambda: baseline(down, est, s_star, seed),
                                          _run_line)
    result = Result(status=status, reason=reason, scenario=sc, scenario_file=info["file"],
                    scenario_sha256=info["sha256"], seed=seed, command=command,
                    estimate=parts.get("estimate"), plan=parts.get("plan"),
                    tracking=parts.get("tracking"), baseline=parts.get("baseline"),
                    s_desired=parts.get("s_desired"), robot=parts.get("robot"), errors=errors,
                    timings=timings)
    if out_dir is not None:
        t0 = time.perf_counter()
        timings["total_s"] = time.perf_counter() - t_all  # the file's: everything but writing it
        result = write_result(result, out_dir)
        timings["write_s"] = time.perf_counter() - t0
        say(f"{'write':<9}{timings['write_s']:8.2f} s  {Path(out_dir)}/: {', '.join(result.files)}")
        from .plots import remove_figures, write_figures

        remove_figures(Path(out_dir) / "figures")  # they would show an earlier run
        if figures is not None:
            # a plotting error is printed and kept in result.errors (result.json is written)
            stage("figures", lambda: write_figures(out_dir, figures, animate),
                  lambda paths: f"{Path(out_dir) / 'figures'}/: {len(paths)} files")
        from .report import REPORT_NAME, write_report

        (Path(out_dir) / REPORT_NAME).unlink(missing_ok=True)  # it would show an earlier run
        if report:
            stage("report", lambda: write_report(out_dir),
                  lambda path: f"{path} ({path.stat().st_size / 1e6:.1f} MB)")
        timings["total_s"] = time.perf_counter() - t_all
    else:
        timings["total_s"] = time.perf_counter() - t_all
    return result


def default_out_dir(name: str) -> Path:
    """./out/<scenario name>, with characters unsafe in a path replaced by '_'."""
    import re

    return Path("out") / (re.sub(r"[^\w.-]+", "_", name).strip("._") or "scenario")
