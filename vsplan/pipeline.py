"""The whole job as one function: validate -> estimate -> plan -> track -> baseline -> write.

``solve(scenario, out_dir, seed, progress)`` is what `vsplan solve` runs; each stage is also a
public function that takes the previous stage's output (``validate``, ``estimate``,
``plan_path``, ``goal``, ``track``, ``baseline``), so a Python user can stop, inspect or
replace any of them. Each stage draws from its own random stream derived from ``seed``, so
every stage is reproducible on its own.

Status: ``estimation_failed``, ``infeasible`` / ``plan_failed``, ``tracking_failed``,
``timeout`` (the time limit ran out; what was done is kept), else ``success``; the baseline
never changes it. An unexpected exception inside a stage is recorded
(``errors``) as that stage's failure, so a job always ends with a result.json that says what
happened; only invalid input (``scenario.ScenarioError``), an unwritable OUT (OSError) and
Ctrl-C / SIGTERM (``stopping.Interrupted``, OUT left as it was) raise.
Data flow, streams and status rules: docs/design.md §1, §13; files: docs/design.md §5.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Callable

import numpy as np

from .geometry import camera_from_parent
from .results import Result, file_sha256
from .scenario import Scenario, ScenarioError, read_source, scenario_from_bytes, validate_scenario

TRACKING_STREAM, BASELINE_STREAM, GOAL_STREAM = 1, 2, 3


def _stream(seed: int, k: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), k])


# --- stages ------------------------------------------------------------------------------------

def validate(scenario, images=None) -> tuple[Scenario, dict]:
    """Load (a path, read once; images as in scenario.load_scenario) or check (a Scenario) and
    return it with {file, sha256, time_s}; ScenarioError. solve() also takes this pair."""
    t0 = time.perf_counter()
    if isinstance(scenario, Scenario):
        scenario = validate_scenario(scenario)  # it carries what validation found (q_desired)
        src = scenario.source or None
        info = {"file": src, "sha256": file_sha256(src) if src else None}
    else:
        path = str(scenario)
        raw = read_source(path)
        info = {"file": path, "sha256": hashlib.sha256(raw).hexdigest()}  # of the bytes loaded
        scenario = scenario_from_bytes(raw, path, images)
    return scenario, {**info, "time_s": time.perf_counter() - t0}


def estimate(scenario: Scenario, seed: int | None = None, views: dict | None = None):
    """Estimate F* in F° from simulated images (estimation.estimate_relative_pose), or from
    the detections in the scenario's images (views of from_images.measure_images)."""
    from .estimation import estimate_relative_pose

    if views is not None:
        from .from_images import estimate_from_images

        return estimate_from_images(scenario, views)
    return estimate_relative_pose(scenario, scenario.seed if seed is None else int(seed))


def detect_views(scenario: Scenario) -> dict:
    """Both views detected in scenario.images (from_images.measure_images); DetectionError."""
    from .from_images import measure_images

    return measure_images(scenario)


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


def goal(scenario: Scenario, est, seed: int | None = None, from_image: bool = False):
    """The goal image (servo.GoalImage): s*, the mean of control.desired_frames images at F*
    (the estimation's image first), and its noise per feature; from_image: the estimation's
    image alone (the desired photograph)."""
    from .servo import desired_image

    if from_image:
        return desired_image(scenario, est.s_desired, 1)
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
    if not np.isfinite(est.rotation_error_deg):
        return f"converged (no true poses to compare); residual {est.residual_px:.3g} px{tail}"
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
          figures: str | None = None, animate: bool = False, report: bool = False,
          time_limit: float | None = None) -> Result:
    """Run the whole job on a scenario (path, Scenario, or validate()'s pair); write OUT if
    out_dir is given.

    seed: None for the scenario's seed. progress: called with one line per stage (None for
    silence). stop_after: 'plan' runs estimation and planning only (`vsplan plan`).
    figures: None, or png | pdf | svg to draw OUT/figures/ from the written files
    (vsplan.plots.write_figures; animate adds the GIFs); figures of an earlier run in OUT are
    removed either way. report: also write OUT/report.html (vsplan.report; an earlier one is
    removed either way). A plotting error is printed, never changes the result.
    time_limit: seconds (wall clock, main thread) for estimation, planning and tracking; when
    they run out the job ends with status 'timeout' and what was done so far.
    OUT is made and checked writable before any work; the outputs are staged and moved in
    together (results.commit_stage), so an interrupted job leaves OUT as it was.
    Returns the Result (also when the job failed); raises ScenarioError for invalid input,
    OSError when OUT cannot be written, stopping.Interrupted on SIGINT / SIGTERM.
    """
    from . import stopping
    from .results import commit_stage, csv_tables, discard_stage, open_stage, write_stage

    if stop_after not in ("plan", "baseline"):
        raise ValueError(f"stop_after must be 'plan' or 'baseline', got {stop_after!r}")
    say = progress or (lambda line: None)
    timings: dict = {}
    errors: dict = {}
    t_all = time.perf_counter()
    running = [""]  # the stage under way, for the timeout message

    def stage(name, fn, describe):
        t0 = time.perf_counter()
        running[0] = name
        failure = None
        try:
            out = fn()
        except ScenarioError:
            raise
        except Exception as exc:  # recorded in result.json, never a traceback (docs/design.md §5)
            stopping.reraise()  # a stop that a library turned into an ordinary error
            out, failure = None, f"{type(exc).__name__}: {exc}"
            errors[name] = failure
        finally:
            timings[f"{name}_s"] = time.perf_counter() - t0
        say(f"{name:<9}{timings[f'{name}_s']:8.2f} s  "
            + (f"error: {failure}" if failure else describe(out)))
        return out

    sc, info = scenario if isinstance(scenario, tuple) else validate(scenario)
    timings["validate_s"] = info["time_s"]
    say(f"{'validate':<9}{timings['validate_s']:8.2f} s  {sc.name}: {sc.summary()}")
    seed = sc.seed if seed is None else int(seed)
    command = "plan" if stop_after == "plan" else "solve"
    parts: dict = {}
    staged = open_stage(out_dir) if out_dir is not None else None  # OUT writable, before work
    try:
        views = None
        if sc.images is not None:  # a detection failure raises before anything is written
            t0 = time.perf_counter()
            views = detect_views(sc)
            timings["detect_s"] = time.perf_counter() - t0
            say(f"{'detect':<9}{timings['detect_s']:8.2f} s  " + "; ".join(
                f"{Path(v.image).name}: {len(v.detections)} entities ({v.matching})"
                + (", cut: " + ", ".join(d.look.label for d in v.detections if d.blob.cut)
                   if any(d.blob.cut for d in v.detections) else "") for v in views.values()))
        try:
            with stopping.time_limit(time_limit):
                status, reason = _run_stages(sc, seed, stop_after, stage, parts, errors, views)
        except stopping.TimeLimitReached as exc:
            status, reason = "timeout", f"{exc} during {running[0] or 'the job'}"
            say(f"{running[0]:<9}{timings.get(f'{running[0]}_s', 0.0):8.2f} s  stopped: {exc}")
        result = Result(status=status, reason=reason, scenario=sc, scenario_file=info["file"],
                        scenario_sha256=info["sha256"], seed=seed, command=command,
                        estimate=parts.get("estimate"), plan=parts.get("plan"),
                        tracking=parts.get("tracking"), baseline=parts.get("baseline"),
                        s_desired=parts.get("s_desired"), errors=errors, timings=timings,
                        detections=views, robot=parts.get("robot"),
                        plan_joints=parts.get("plan_joints"))
        if staged is not None:
            t0 = time.perf_counter()
            timings["total_s"] = time.perf_counter() - t_all  # the file's: all but writing it
            tables = csv_tables(result)  # the report takes the numbers, not the files' text
            result = write_stage(result, staged, out_dir, tables)
            if figures is not None:
                from .plots import write_figures

                # a plotting error is printed and kept in result.errors (result.json is written)
                stage("figures", lambda: write_figures(staged, figures, animate),
                      lambda paths: f"{Path(out_dir) / 'figures'}/: {len(paths)} files")
            if report:
                from .report import REPORT_NAME, write_report

                stage("report", lambda: write_report(staged, tables=tables, scenario=sc),
                      lambda path: f"{Path(out_dir) / REPORT_NAME} "
                      f"({path.stat().st_size / 1e6:.1f} MB)")
            commit_stage(staged, out_dir)
            timings["write_s"] = time.perf_counter() - t0
            say(f"{'write':<9}{timings['write_s']:8.2f} s  {Path(out_dir)}/: "
                f"{', '.join(result.files)}")
    finally:
        if staged is not None:
            discard_stage(staged)
    timings["total_s"] = time.perf_counter() - t_all
    return result


def _run_stages(sc: Scenario, seed: int, stop_after: str, stage, parts: dict, errors: dict,
                views: dict | None) -> tuple[str, str]:
    """Estimate (from the detections `views`, if any), plan, and (stop_after 'baseline',
    with a true scene) measure s*, track and run the baseline; fills parts and returns
    (status, reason)."""
    est = stage("estimate", lambda: estimate(sc, seed, views),
                lambda e: _estimate_line(e, sc.units))
    parts["estimate"] = est
    down = sc if est is None else believed_scenario(sc, est)  # every later stage believes est.K
    if est is None or not est.converged:
        return "estimation_failed", (f"estimation: {est.reason}" if est is not None
                                     else f"estimation raised {errors['estimate']}")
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
        from .arm_servo import plan_joints

        # a reported check of the free-camera plan; it changes neither the plan nor the status
        out = stage("robot", lambda: (check_plan(sc, plan), plan_joints(sc, plan)),
                    lambda v: verdict_line(v[0]))
        parts["robot"], parts["plan_joints"] = out if out is not None else (None, None)
    if sc.robot is not None and sc.robot.planning == "joints":
        plan, status, reason = _joint_stage(sc, down, est, plan, stage, parts, errors)
    if stop_after == "baseline" and sc.has_truth:  # tracking needs the true scene
        s_star = stage("goal", lambda: goal(down, est, seed, from_image=views is not None),
                       (lambda g: "s* = the features detected in the desired image")
                       if views else _goal_line)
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
    return status, reason


def _joint_stage(sc: Scenario, down: Scenario, est, free, stage, parts: dict, errors: dict):
    """Plan the joint polynomials (from the free-camera plan `free`, if it succeeded), check
    them and make the joint plan the plan; result.json `robot` keeps the free plan's verdict
    and adds `plan_used`, `free_plan` and `joint_plan` (docs/design.md §17). Returns (plan,
    status, reason)."""
    from .arm import check_plan, plan_joint_path, verdict_line
    from .planner import problem_from_scenario

    problem = problem_from_scenario(down, est.initial, est.desired)
    plan = stage("joints", lambda: plan_joint_path(sc, problem, free), _plan_line)
    verdict = dict(parts.get("robot") or {})
    verdict["free_plan"] = None if free is None else {"status": free.status,
                                                      "message": free.message}
    verdict["plan_used"] = "joints"
    if plan is not None and plan.success:
        verdict["joint_plan"] = stage("arm", lambda: check_plan(sc, plan),
                                      lambda v: verdict_line(v, "joint plan"))
    parts["plan_joints"] = None  # the free plan's joints; the joint plan's are in plan.csv
    parts["robot"], parts["plan"] = verdict, plan
    if plan is None:
        return None, "plan_failed", f"joint planning raised {errors['joints']}"
    if plan.success:
        return plan, "success", plan.message
    # What the arm could not do along the camera path that exists: the joint, where, by how much.
    why = f"; {verdict_line(verdict)}" if verdict.get("first_violation") else ""
    return plan, plan.status, plan.message + why


def default_out_dir(name: str) -> Path:
    """./out/<scenario name>, with characters unsafe in a path replaced by '_'."""
    import re

    return Path("out") / (re.sub(r"[^\w.-]+", "_", name).strip("._") or "scenario")
