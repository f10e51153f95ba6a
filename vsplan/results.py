"""Result of a `vsplan solve` job and the files it writes (docs/design.md §5), written atomically.

``Result`` gathers what the stages returned (``Estimate``, ``Plan``, the tracking and baseline
``Execution``), the status and its reason, and timings; ``Result.to_dict()`` is the content of
``result.json``. The files of a run are written in a staging directory inside OUT and moved
in together with signals held back (``open_stage``, ``write_stage``, ``commit_stage``), and
``result.json`` last: when it exists, the CSV files it lists are complete and belong to it.
Output files of an earlier run that this run did not produce are removed, so OUT holds one
run, never a mix, whether the job ends, fails or is interrupted.

Files: ``result.json`` (NaN written as null; carries the scenario), ``plan.csv`` (planned pose
in F°), ``tracking.csv`` / ``baseline.csv`` (true pose in the world, twist in the camera frame,
features, margins per step), with a robot ``joints.csv`` / ``baseline_joints.csv`` (t, q, dq)
and ``plan_joints.csv`` (w, q); columns and units in docs/design.md §5.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .joint_path import JOINT_UNITS
from .scenario import Scenario, scenario_to_dict, write_text_atomic

STATUSES = ("success", "infeasible", "plan_failed", "estimation_failed", "tracking_failed",
            "timeout")
PLAN_ROWS = 201
OUTPUT_FILES = ("result.json", "plan.csv", "tracking.csv", "baseline.csv", "plan_joints.csv",
                "joints.csv", "baseline_joints.csv")
PLAN_HEADER = ["w", "tx", "ty", "tz", "qx", "qy", "qz",
               "r11", "r12", "r13", "r21", "r22", "r23", "r31", "r32", "r33"]
TRACK_HEADER = ["t", "w", "tx", "ty", "tz", "r11", "r12", "r13", "r21", "r22", "r23",
                "r31", "r32", "r33", "vx", "vy", "vz", "wx", "wy", "wz"]


# --- JSON ------------------------------------------------------------------------------------

def plain(x):
    """x with numpy types, tuples and paths made JSON-native; NaN and +-inf become None."""
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return plain(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, Path):
        return str(x)
    return x


def json_text(data: dict) -> str:
    """Strict JSON text (allow_nan=False: a non-finite number is a bug, never 'NaN')."""
    return json.dumps(plain(data), indent=2, allow_nan=False) + "\n"


def file_sha256(path) -> str | None:
    """Hex SHA-256 of a file's bytes, or None when it cannot be read."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


# --- the result --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Result:
    """Everything one job produced; stages that did not run are None."""

    status: str  # one of STATUSES
    reason: str
    scenario: Scenario = field(repr=False)
    scenario_file: str | None
    scenario_sha256: str | None
    seed: int
    command: str = "solve"  # solve | plan
    estimate: object = field(default=None, repr=False)  # estimation.Estimate
    plan: object = field(default=None, repr=False)  # planner.Plan
    tracking: object = field(default=None, repr=False)  # servo.Execution
    baseline: object = field(default=None, repr=False)  # servo.Execution
    s_desired: object = field(default=None, repr=False)  # servo.GoalImage: s* used by the servo
    robot: dict | None = None  # arm.check_plan verdict of the plan (scenarios with a robot)
    errors: dict = field(default_factory=dict)  # stage -> unexpected exception text
    timings: dict = field(default_factory=dict)  # stage -> seconds
    out_dir: str | None = None
    files: tuple = ()
    detections: dict | None = field(default=None, repr=False)  # view -> from_images.ViewDetection
    plan_joints: object = field(default=None, repr=False)  # arm_servo.PlanJoints (free plan)

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")

    def is_success(self) -> bool:
        return self.status == "success"

    def to_dict(self) -> dict:
        """The content of result.json (docs/design.md §5)."""
        sc = self.scenario
        est, plan = self.estimate, self.plan
        goal = None
        if self.s_desired is not None:
            goal = dict(self.s_desired.to_dict(), s=np.asarray(self.s_desired.s).tolist())
        return plain({
            "status": self.status,
            "reason": self.reason,
            "command": self.command,
            "vsplan_version": __version__,
            "scenario": {"name": sc.name, "file": self.scenario_file, "sha256": self.scenario_sha256,
                         "units": sc.units, "summary": sc.summary(),
                         # the scenario itself, so that `vsplan plot OUT` needs nothing else
                         "data": scenario_to_dict(sc, rotations="R")},
            "seed": self.seed,
            "features": feature_labels(sc),
            "estimation": est.to_dict() if est is not None else None,
            "plan": plan.to_dict() if plan is not None else None,
            "robot": self.robot,
            "plan_joints": None if self.plan_joints is None else {
                "source": "follow", "rows": len(self.plan_joints.w)},
            "desired_features": goal,
            "tracking": self.tracking.to_dict() if self.tracking is not None else None,
            "baseline": self.baseline.to_dict() if self.baseline is not None else None,
            "detections": ({k: v.to_dict() for k, v in self.detections.items()}
                           if self.detections else None),
            "errors": dict(self.errors),
            "timings": dict(self.timings),
            "files": list(self.files),
        })


def feature_labels(scenario: Scenario) -> list[str]:
    """'sphere[0].xc', ..., 'point[1].y': the order of the stacked feature vector."""
    out = []
    for lab, e in zip(scenario.target.labels, scenario.target.entities):
        names = ("xc", "yc", "s3") if e.feature_size == 3 else ("x", "y")
        out += [f"{lab}.{n}" for n in names[: e.feature_size]]
    return out


# --- CSV -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Table:
    """One CSV file's content in memory: values (rows, k) of its first k columns, and text
    (rows,) of a last column of words (tracking.csv's phase), else ()."""

    header: tuple
    values: np.ndarray
    text: tuple = ()

    def csv(self) -> str:
        """The file's text: every number as repr(float) (shortest digits that read back to
        the same float; 'nan', 'inf', '-inf'), one pass over all rows."""
        lines = [",".join(self.header)]
        M = np.asarray(self.values, dtype=float).tolist()  # Python floats
        if self.text:
            lines += [",".join(map(repr, row)) + "," + end for row, end in zip(M, self.text)]
        else:
            lines += [",".join(map(repr, row)) for row in M]
        return "\n".join(lines) + "\n"


def plan_table(plan, rows: int = PLAN_ROWS) -> Table:
    """plan.csv: the planned pose in F° at `rows` (>= 2) evenly spaced w in [0, 1] (mapped
    evaluations over all w, not one call per row)."""
    arm = plan.problem.robot  # a joint plan: its joints q1..qn (rad) too
    ws = np.linspace(0.0, 1.0, int(rows))
    R, t = plan.pose_arrays(ws)
    Q = plan.joints(ws) if arm is not None else np.zeros((len(ws), 0))
    M = np.column_stack([ws, t, plan.cayley(ws), R.reshape(-1, 9), Q])
    return Table(tuple(PLAN_HEADER + ([f"q{k + 1}" for k in range(arm.shape.n)] if arm else [])), M)


def tracking_table(execution) -> Table:
    """tracking.csv / baseline.csv: one row per recorded step of an Execution."""
    from .servo import PHASES

    n, m = execution.steps, execution.s_meas.shape[1]  # every record has n rows
    kinds = execution.check.kind_margins() if execution.check is not None else {}
    header = (TRACK_HEADER + [f"s{k}_meas" for k in range(m)] + [f"s{k}_plan" for k in range(m)]
              + [f"margin_{kind}" for kind in kinds] + ["phase"])
    M = np.column_stack([execution.t, execution.w, execution.tvec, execution.R.reshape(n, 9),
                         execution.twist, execution.s_meas, execution.s_ref,
                         *(kinds[kind] for kind in kinds)])
    return Table(tuple(header), M, tuple(PHASES[int(p)] for p in execution.phase))


def joints_table(execution) -> Table:
    """joints.csv / baseline_joints.csv: t, q1..qn (rad), dq1..dqn (rad/s applied from t
    to the next row) per recorded step of an Execution through the arm."""
    J = execution.joints
    n = len(J.joints)
    k = min(len(execution.t), len(J.q), len(J.dq))
    header = ["t"] + [f"q{i + 1}" for i in range(n)] + [f"dq{i + 1}" for i in range(n)]
    return Table(tuple(header), np.column_stack([execution.t[:k], np.reshape(J.q, (-1, n))[:k],
                                                np.reshape(J.dq, (-1, n))[:k]]))


def plan_joints_table(pj) -> Table:
    """plan_joints.csv: w, q1..qn (rad) of an arm_servo.PlanJoints."""
    n = len(pj.joints)
    k = min(len(pj.w), len(pj.q))
    return Table(tuple(["w"] + [f"q{i + 1}" for i in range(n)]),
                 np.column_stack([np.asarray(pj.w, float)[:k],
                                  np.reshape(np.asarray(pj.q, float), (-1, n))[:k]]))


def csv_tables(result: Result) -> dict:
    """File name -> Table of every CSV file the result has (docs/design.md §5)."""
    tables = {}
    if result.plan is not None and getattr(result.plan, "success", False):
        tables["plan.csv"] = plan_table(result.plan)
    if result.tracking is not None:
        tables["tracking.csv"] = tracking_table(result.tracking)
    if result.baseline is not None:
        tables["baseline.csv"] = tracking_table(result.baseline)
    if result.plan_joints is not None:  # a free-camera plan's (a joint plan's are in plan.csv)
        tables["plan_joints.csv"] = plan_joints_table(result.plan_joints)
    for name, run in (("joints.csv", result.tracking), ("baseline_joints.csv", result.baseline)):
        if run is not None and getattr(run, "joints", None) is not None:
            tables[name] = joints_table(run)
    return tables


def write_result(result: Result, out_dir) -> Result:
    """Write OUT/result.json and the CSV files the result has, as one set; returns it with
    files set. The files are written in a staging directory and moved in by commit_stage, so
    OUT holds the earlier run or this one, never a mix (write_stage and commit_stage)."""
    stage = open_stage(out_dir)
    try:
        result = write_stage(result, stage, out_dir)
        commit_stage(stage, out_dir)
    finally:
        discard_stage(stage)
    return result


def open_stage(out_dir) -> Path:
    """Make OUT (and parents) and a fresh staging directory in it: OUT/.vsplan-*.tmp/ (those
    a killed run left are removed: a run owns its OUT).

    Called before any work, so an unwritable OUT, or a directory where an output file goes,
    is found at once (OSError)."""
    from .stopping import register_scratch

    from .report import REPORT_NAME

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name in (*OUTPUT_FILES, REPORT_NAME):  # the commit would fail there, after the work
        if (out / name).is_dir():
            raise IsADirectoryError(errno.EISDIR, "a directory holds the place of an output "
                                    "file", str(out / name))
    for stale in (*out.glob(".vsplan-*.tmp"), *out.glob(".figures-*.tmp")):
        shutil.rmtree(stale, ignore_errors=True)  # left by a killed run (SIGKILL, power loss)
    stage = Path(tempfile.mkdtemp(prefix=".vsplan-", suffix=".tmp", dir=out))
    register_scratch(stage)
    return stage


def write_stage(result: Result, stage, out_dir, tables: dict | None = None) -> Result:
    """Write result.json and the result's CSV files into the staging directory (every text
    is made before any file is written); returns the result with out_dir and files set.
    tables: csv_tables(result), when the caller has them already."""
    from dataclasses import replace

    tables = csv_tables(result) if tables is None else tables
    texts = {name: table.csv() for name, table in tables.items()}
    result = replace(result, out_dir=str(Path(out_dir)), files=tuple(texts) + ("result.json",))
    texts["result.json"] = json_text(result.to_dict())
    for name, text in texts.items():
        write_text_atomic(Path(stage) / name, text)
    return result


def commit_stage(stage, out_dir) -> None:
    """Move the staged outputs into OUT with signals held back (stopping.deferred).

    The old result.json goes first and the new one comes last, and output files of an
    earlier run that the stage does not have are removed: even a SIGKILL half-way leaves no
    result.json that describes files which are not its own. OUT/figures/ is replaced whole
    (plots.install_figures; without new figures the old ones are removed: they would show an
    earlier run)."""
    from .plots import install_figures, remove_figures
    from .report import REPORT_NAME
    from .stopping import deferred

    stage, out = Path(stage), Path(out_dir)
    names = (*OUTPUT_FILES[1:], REPORT_NAME)  # result.json comes last
    with deferred():
        if (out / "result.json").exists():
            os.unlink(out / "result.json")
        for name in names:
            if (stage / name).exists():
                os.replace(stage / name, out / name)
            elif (out / name).exists():
                os.unlink(out / name)
        if (stage / "figures").is_dir():
            install_figures(stage / "figures", out / "figures")
        else:
            remove_figures(out / "figures")
        os.replace(stage / "result.json", out / "result.json")


def discard_stage(stage) -> None:
    """Remove a staging directory and whatever is left in it (after a commit: nothing)."""
    from .stopping import release_scratch

    release_scratch(stage)


def replace_dir(new, target) -> None:
    """Put directory `new` in place of `target` (which may not exist); the old one is removed.

    Two renames in the same directory, with signals held back: a reader finds the old
    directory or the new one, whole."""
    from .stopping import deferred

    new, target = Path(new), Path(target)
    with deferred():
        old = None
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}-old-", suffix=".tmp",
                                        dir=target.parent))
            os.replace(target, old / target.name)
        os.replace(new, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


# --- human-readable summary ----------------------------------------------------------------------

def _num(v, unit: str = "") -> str:
    if v is None or not math.isfinite(float(v)):
        return "-"
    return f"{float(v):.3g}{unit}"


def _arm_cell(a: dict | None) -> str:
    """'limit q1' (a protective stop) / 'ok' / 'speed_limited' ...: what a run through the arm
    hit (result.json tracking.arm)."""
    if not a:
        return "-"
    stop = a.get("stop")
    return f"limit {stop['constraint'].split()[1]}" if stop else a["outcome"]


def summary_rows(d: dict) -> tuple[list[str], list[list[str]], list[str]]:
    """(head lines, table rows (the first is the header), violation notes) of a result.json dict.

    The one summary of a job: `vsplan solve` prints it (summary_table), report.html shows it.
    """
    from .servo import describe_event

    u = (d.get("scenario") or {}).get("units", "")
    head = [f"status: {d['status']}" + (f" ({d['reason']})" if d.get("reason") else "")]
    est = d.get("estimation")
    if est is not None:
        head.append(f"estimate of F* in F°: rotation error {_num(est.get('rotation_error_deg'))} "
                    f"deg, translation error {_num(est.get('translation_error'))} {u}")
    plan = d.get("plan")
    execs = [("execution", d.get("tracking")), ("baseline", d.get("baseline"))]
    runs = [("plan", plan)] + execs
    mins = [(name, (sec or {}).get("min_margin") or None) for name, sec in runs]
    kinds = list(dict.fromkeys(k for _, mm in mins if mm for k in mm))
    units = {"depth": u, "fov": "px", "occlusion": "deg", "collision": u, "visibility": u,
             **JOINT_UNITS}
    rows = [["min margin"] + [name for name, _ in runs]]
    for kind in kinds:
        rows.append([f"{kind} ({units.get(kind, '')})"]
                    + [_num(mm.get(kind)) if mm else "-" for _, mm in mins])
    row_t, row_r = ["final translation", "-"], ["final rotation (deg)", "-"]
    row_v = ["violations", str(len(plan.get("violations") or [])) if plan is not None else "-"]
    bases = set()
    for _, ex in execs:
        if ex is None:
            row_t.append("-"); row_r.append("-"); row_v.append("-")
            continue
        rel = ex.get("final_translation_error_relative")
        row_t.append(f"{_num(100 * rel if rel is not None else None)} %")
        bases.add(ex.get("final_translation_error_relative_to") or "distance travelled")
        row_r.append(_num(ex.get("final_rotation_error_deg")))
        row_v.append(str(len(ex.get("violations") or [])) + ("" if ex.get("success") else
                                                             " (failed)"))
    rows += [row_t, row_r, row_v]
    arms = [(name, (ex or {}).get("arm")) for name, ex in execs]
    if any(a for _, a in arms):  # executed through the arm: what it hit
        rows.append(["arm", "-"] + [_arm_cell(a) for _, a in arms])
    notes = [f"final translation in % of the {' / '.join(sorted(bases))}"] if bases else []
    notes += [f"{name} arm: {a['stop']['message']}" for name, a in arms if a and a.get("stop")]
    notes += [f"{name} violation: {describe_event(v, u)}"
              for name, ex in execs if ex is not None for v in (ex.get("violations") or [])[:5]]
    return head, rows, notes


def summary_table(result: Result) -> str:
    """The final summary of `vsplan solve`: status, pose errors, minimum margins per stage."""
    head, rows, notes = summary_rows(result.to_dict())
    width = 22
    lines = head + [f"{r[0]:<{width}}" + "".join(f"{c:>12}" for c in r[1:]) for r in rows]
    return "\n".join(lines + [f"  {n}" for n in notes])
