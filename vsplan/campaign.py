"""Robustness campaigns: many perturbed pipeline runs, locally or on Dask, with nothing lost.

A campaign spec (YAML, ``CAMPAIGN_SPEC``) names scenes (a scenario file relative to the spec,
or generator parameters), runs per scene, perturbation ranges (image noise in px, calibration
error in %, initial rotation in deg and translation in scenario units) and a seed. Run i is
fully determined by (seed, i) through ``run_streams``, whatever the executor, the number of
workers, the finishing order or a resume.

Each run executes in a sandbox interpreter (a fresh ``python -c`` process, one run at a time),
driven by a worker thread (``local_rows``) or by a Dask worker (``dask_rows``); a run that
raises, times out or kills its sandbox is recorded as ``error`` / ``timeout`` / ``crashed``
and the campaign goes on. OUT holds ``campaign.json``, ``runs.csv`` (appended and fsync'ed
per run; ``--resume`` continues it), ``summary.json`` and ``figures/``.
Perturbation model, sandboxes and file contents: docs/design.md §11.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import pickle
import queue
import select
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from importlib import import_module
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from . import __version__
from .geometry import rotvec_from_matrix
from .limits import MAX_CAMPAIGN_RUNS, MAX_TIME_S, WORKERS_PER_CORE, cores, max_workers
from .spec import Ctx, Field, FieldError, ListOf, Number, Object, String, check, load_yaml, show

PIPELINE_RUN = "vsplan.campaign:pipeline_run"
FAULT_STATUSES = ("invalid", "error", "timeout", "crashed")
MARGIN_KINDS = ("depth", "fov", "occlusion", "collision", "visibility")
# Columns every row has, before the run function's own columns.
RUN_COLUMNS = [
    "index", "scene", "run", "seed", "scene_seed", "tries",
    "noise_std_px", "calib_fx_pct", "calib_fy_pct", "calib_cx_pct", "calib_cy_pct",
    "calib_error_pct", "initial_rotation_deg", "initial_translation", "turn_deg",
    "status", "reason", "elapsed_s",
]
# Columns that measure time (they differ between executions; everything else must not).
TIME_COLUMNS = ("elapsed_s", "plan_solve_time_s", "plan_time_s", "total_time_s")
STARTUP_TIMEOUT_S = 300.0  # a sandbox's interpreter start and imports (a loaded machine is slow)


class CampaignError(ValueError):
    """Invalid campaign input (spec, output directory, resume mismatch): one line."""


# --- the spec --------------------------------------------------------------------------------

@dataclass(frozen=True)
class RangeNode:
    """A spec node: a number (>= 0) or [lo, hi] with 0 <= lo <= hi; checked to (lo, hi).

    zero_low: a single number p means [0, p] (a maximum) instead of [p, p] (a fixed value).
    """

    zero_low: bool = False
    maximum: float | None = None

    def describe(self) -> str:
        return "number or [lo, hi]"

    def check(self, value, path: str, line, ctx: Ctx):
        el = Number(minimum=0, maximum=self.maximum)
        if isinstance(value, (list, tuple)):
            if len(value) != 2:
                raise FieldError(path, f"must be a number or [lo, hi], got a list of "
                                 f"{len(value)} items", line)
            lo, hi = (el.check(v, f"{path}[{i}]", line, ctx) for i, v in enumerate(value))
            if lo > hi:
                raise FieldError(path, f"must have lo <= hi, got [{show(lo)}, {show(hi)}]", line)
            return (float(lo), float(hi))
        v = float(el.check(value, path, line, ctx))
        return (0.0, v) if self.zero_low else (v, v)

    def json(self) -> dict:
        num: dict = {"type": "number", "minimum": 0}
        if self.maximum is not None:
            num["maximum"] = self.maximum
        return {"oneOf": [num, {"type": "array", "items": num, "minItems": 2, "maxItems": 2}]}


_GENERATOR = Object(
    {
        "spheres": Field(Number(integer=True, minimum=0), "number of target spheres", default=3),
        "points": Field(Number(integer=True, minimum=0), "number of target points", default=0),
        "obstacles": Field(Number(integer=True, minimum=0), "number of obstacles", default=1),
        "calibration_pct": Field(Number(minimum=0, maximum=49), "K_estimated error of the "
                                 "generated scene (%, before the perturbation)", default=2.0),
        "noise_std_px": Field(Number(minimum=0), "image noise std of the generated scene (px)",
                              default=0.5),
        "rotation_deg": Field(RangeNode(maximum=180), "rotation of the generated initial pose "
                              "from the desired one (deg): a value or [lo, hi]",
                              default=[20.0, 70.0]),
    },
    "vsplan.generate.generate_scenario parameters; every run draws a new scene",
)
_SCENE = Object(
    {
        "scenario": Field(String(nonempty=True), "scenario file, relative to the spec file",
                          default_note="give scenario or generator"),
        "generator": Field(_GENERATOR, "generated scenes", default_note="give scenario or "
                           "generator"),
        "name": Field(String(nonempty=True), "scene name in runs.csv",
                      default_note="the scenario's name, or generated-<n>s-<m>p-<k>o"),
        "runs": Field(Number(integer=True, minimum=1), "number of runs of this scene",
                      default_note="the spec's runs"),
    },
    "one scene of the campaign",
    one_of=(("scenario", "generator"),),
)
_PERTURBATION = Object(
    {
        "noise_std_px": Field(RangeNode(), "image noise std (px): a value or [lo, hi]",
                              default_note="the scene's"),
        "noise_clip_px": Field(Number(exclusive_minimum=0), "noise clip (px)",
                               default_note="the scene's"),
        "calibration_pct": Field(RangeNode(zero_low=True, maximum=49), "relative error of each "
                                 "of fx, fy, cx, cy in K_estimated vs the true K (%): p = [0, p]",
                                 default_note="the scene's K_estimated"),
        "initial_rotation_deg": Field(RangeNode(zero_low=True, maximum=90), "rotation of the "
                                      "initial pose about a random axis (deg): p = [0, p]",
                                      default=0),
        "initial_translation": Field(RangeNode(zero_low=True), "displacement of the initial "
                                     "camera centre in a random direction (length): p = [0, p]",
                                     default=0),
    },
    "perturbation ranges, drawn independently for every run",
)
CAMPAIGN_SPEC = Object(
    {
        "name": Field(String(nonempty=True), "campaign name", default_note="the file name"),
        "description": Field(String(), "what the campaign measures", default=""),
        "seed": Field(Number(integer=True, minimum=0), "campaign seed: run i depends on "
                      "(seed, i) only", required=True),
        "runs": Field(Number(integer=True, minimum=1), "runs per scene", required=True),
        "scenario": Field(String(nonempty=True), "one scene: a scenario file (relative to the "
                          "spec)", default_note="or scenes"),
        "generator": Field(_GENERATOR, "one scene: generated", default_note="or scenes"),
        "scenes": Field(ListOf(_SCENE, min_items=1), "several scenes, run one after the other",
                        default_note="or scenario, or generator"),
        "perturbation": Field(_PERTURBATION, "perturbation ranges", default={}),
        "timeout_s": Field(Number(exclusive_minimum=0, maximum=MAX_TIME_S),
                           "per-run time limit (s)", default=600.0),
        "max_tries": Field(Number(integer=True, minimum=1, maximum=1000), "draws of a "
                           "perturbation before a run is recorded as invalid", default=20),
    },
    "A vsplan campaign: scenes x runs, each run perturbed from (seed, run index).",
    one_of=(("scenario", "generator", "scenes"),),
)


@dataclass(frozen=True)
class Scene:
    """One scene of a campaign: a validated scenario as plain data, or generator parameters."""

    name: str
    runs: int
    data: dict | None = field(default=None, repr=False)  # scenario_to_dict(..., rotations='R')
    generator: dict | None = None
    source: str = ""  # the scenario file
    sha256: str = ""  # of the scenario data (JSON), to recognise the scene on --resume


@dataclass(frozen=True)
class Campaign:
    """A checked campaign spec: scenes, runs, perturbation ranges, seed, limits."""

    name: str
    seed: int
    scenes: tuple
    perturbation: dict  # key -> (lo, hi) or a number (noise_clip_px)
    timeout_s: float = 600.0
    max_tries: int = 20
    description: str = ""
    source: str = ""

    @property
    def total(self) -> int:
        return sum(sc.runs for sc in self.scenes)

    def locate(self, index: int) -> tuple[int, int]:
        """(scene number, run number within the scene) of a campaign run index."""
        if not 0 <= index < self.total:
            raise ValueError(f"run index must be in [0, {self.total}), got {index}")
        for j, sc in enumerate(self.scenes):
            if index < sc.runs:
                return j, index
            index -= sc.runs
        raise AssertionError("unreachable")

    def identity(self) -> dict:
        """What makes the rows (a resume must match it): everything but the time limit."""
        return {
            "seed": self.seed,
            "scenes": [{"name": s.name, "runs": s.runs, "source": s.source, "sha256": s.sha256,
                        "generator": s.generator} for s in self.scenes],
            "perturbation": {k: list(v) if isinstance(v, tuple) else v
                             for k, v in sorted(self.perturbation.items())},
            "max_tries": self.max_tries,
        }


def with_runs(c: Campaign, runs: int) -> Campaign:
    """The campaign with `runs` runs of every scene (``vsplan campaign --runs``: a first look)."""
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise CampaignError(f"--runs must be an integer >= 1, got {runs!r}")
    if runs * len(c.scenes) > MAX_CAMPAIGN_RUNS:
        raise CampaignError(f"--runs: {runs} runs x {len(c.scenes)} scenes is more than "
                            f"{MAX_CAMPAIGN_RUNS} runs")
    return replace(c, scenes=tuple(replace(sc, runs=runs) for sc in c.scenes))


def _runs_differ(old: dict, new: dict) -> str | None:
    """A message when two identities differ only in the runs per scene, else None."""
    def without_runs(ident):
        return dict(ident, scenes=[dict(sc, runs=None) for sc in ident.get("scenes", [])])

    if old == new or without_runs(old) != without_runs(new):
        return None
    before = sorted({sc["runs"] for sc in old["scenes"]})
    now = sorted({sc["runs"] for sc in new["scenes"]})
    return (f"was recorded with {'/'.join(map(str, before))} runs per scene, this call asks for "
            f"{'/'.join(map(str, now))}: resume with the same --runs (or none, if it came from "
            "the spec), or use another output directory")


def _data_sha256(data: dict) -> str:
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _generated_name(g: dict) -> str:
    return f"generated-{g['spheres']}s-{g['points']}p-{g['obstacles']}o"


def campaign_from_dict(data, source: str = "") -> Campaign:
    """Check plain spec data and load its scenes; CampaignError 'file: path: problem (line n)'."""
    from .scenario import ScenarioError, load_scenario, scenario_to_dict

    ctx = Ctx()
    where = f"{source}: " if source else ""
    try:
        if data is None:
            raise FieldError("", "the spec is empty (expected a mapping with seed, runs, and "
                             "scenario, generator or scenes)")
        spec = check(CAMPAIGN_SPEC, data, "", ctx)
    except FieldError as exc:
        line = exc.line if exc.line is not None else ctx.line_for(exc.path)
        raise CampaignError(where + str(FieldError(exc.path, exc.problem, line))) from None
    base_dir = Path(source).parent if source else Path(".")
    entries = spec.get("scenes") or [{k: spec[k] for k in ("scenario", "generator") if k in spec}]
    scenes = []
    for j, entry in enumerate(entries):
        path = f"scenes[{j}]" if "scenes" in spec else ""
        runs = int(entry.get("runs", spec["runs"]))
        if "generator" in entry:
            g = {k: entry["generator"].get(k, f.default) for k, f in _GENERATOR.fields.items()}
            g = {k: int(v) if k in ("spheres", "points", "obstacles") else
                 tuple(float(x) for x in v) if k == "rotation_deg" else float(v)
                 for k, v in g.items()}
            try:  # impossible counts fail here, not in every run
                from .generate import check_counts
                check_counts(g["spheres"], g["points"], g["obstacles"])
            except ValueError as exc:
                key = f"{path}.generator" if path else "generator"
                raise CampaignError(f"{where}{key}: {exc}") from None
            name = entry.get("name", _generated_name(g))
            scenes.append(Scene(name, runs, generator=g, sha256=_data_sha256(g)))
            continue
        file = base_dir / entry["scenario"]
        try:
            s = load_scenario(file)
        except ScenarioError as exc:
            key = f"{path + '.' if path else ''}scenario"
            raise CampaignError(f"{where}{key}: {exc.source or file}: {exc}") from None
        scene_data = scenario_to_dict(s, rotations="R")
        scenes.append(Scene(entry.get("name", s.name), runs, data=scene_data,
                            source=str(entry["scenario"]), sha256=_data_sha256(scene_data)))
    total = sum(sc.runs for sc in scenes)
    if total > MAX_CAMPAIGN_RUNS:
        raise CampaignError(f"{where}runs: {total} runs in all scenes is more than "
                            f"{MAX_CAMPAIGN_RUNS} (a documented limit)")
    names = [s.name for s in scenes]
    for j, n in enumerate(names):
        if n in names[:j]:
            raise CampaignError(f"{where}scenes[{j}].name: {n!r} is used by an earlier scene "
                                "(give each scene a distinct name)")
    return Campaign(
        name=spec.get("name", Path(source).stem if source else "campaign"),
        seed=int(spec["seed"]), scenes=tuple(scenes),
        perturbation=dict(spec.get("perturbation", {})),
        timeout_s=float(spec.get("timeout_s", 600.0)), max_tries=int(spec.get("max_tries", 20)),
        description=spec.get("description", ""), source=str(source),
    )


def load_campaign(path) -> Campaign:
    """Read and check a campaign spec file; CampaignError with the file, field and line."""
    from .scenario import ScenarioError, read_source

    path = str(path)
    try:  # at most MAX_FILE_BYTES, and a named pipe without a writer does not block
        text = read_source(path, "a campaign spec").decode("utf-8")
    except ScenarioError as exc:
        raise CampaignError(f"{path}: {exc.problem}") from None
    except UnicodeDecodeError as exc:
        raise CampaignError(f"{path}: cannot read the file: {exc}") from None
    try:
        data = load_yaml(text)
    except FieldError as exc:
        raise CampaignError(f"{path}: {exc}") from None
    return campaign_from_dict(data, source=path)


# --- one run: its streams, its perturbed scenario ---------------------------------------------

def run_streams(seed: int, index: int) -> tuple[np.random.Generator, int, int]:
    """(perturbation RNG, pipeline seed, generator seed) of run `index`: (seed, index) only."""
    pert, run, gen = np.random.SeedSequence(int(seed), spawn_key=(int(index),)).spawn(3)
    return (np.random.default_rng(pert), int(run.generate_state(1)[0]),
            int(gen.generate_state(1)[0]))


def _uniform(rng: np.random.Generator, r: tuple) -> float:
    lo, hi = r
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def draw_perturbation(rng: np.random.Generator, ranges: dict) -> dict:
    """One draw from the ranges: noise std, the 4 calibration errors (%), the initial-pose
    rotation (rotvec, rad, world frame) and displacement (length). Always draws the same
    number of values, so a key's range never shifts another key's draw."""
    out = {}
    noise = _uniform(rng, ranges.get("noise_std_px", (0.0, 0.0)))
    if "noise_std_px" in ranges:
        out["noise_std_px"] = noise
    mags = [_uniform(rng, ranges.get("calibration_pct", (0.0, 0.0))) for _ in range(4)]
    signs = rng.choice([-1.0, 1.0], size=4)
    if "calibration_pct" in ranges:
        out["calib_pct"] = [float(m * s) for m, s in zip(mags, signs)]
    angle = np.radians(_uniform(rng, ranges.get("initial_rotation_deg", (0.0, 0.0))))
    axis = _unit(rng)
    length = _uniform(rng, ranges.get("initial_translation", (0.0, 0.0)))
    direction = _unit(rng)
    out["rotvec"] = angle * axis
    out["displacement"] = length * direction
    return out


def perturb(scenario, p: dict, noise_clip_px: float | None = None):
    """The scenario with a drawn perturbation applied (not validated)."""
    from .geometry import Pose, matrix_from_rotvec
    from .scenario import Noise

    cam = scenario.camera
    noise = cam.noise
    if "noise_std_px" in p or noise_clip_px is not None:
        noise = Noise(std_px=float(p.get("noise_std_px", noise.std_px)),
                      clip_px=float(noise_clip_px if noise_clip_px is not None else noise.clip_px))
    K_est = cam.K_estimated
    if "calib_pct" in p:
        K_est = np.array(cam.K, float)
        for (i, j), e in zip(((0, 0), (1, 1), (0, 2), (1, 2)), p["calib_pct"]):
            K_est[i, j] = cam.K[i, j] * (1.0 + 0.01 * e)
    initial = Pose(matrix_from_rotvec(p["rotvec"]) @ scenario.initial.R,
                   scenario.initial.t + p["displacement"])
    return replace(scenario, camera=replace(cam, K_estimated=K_est, noise=noise), initial=initial)


def calibration_errors_pct(scenario) -> list[float]:
    """Relative error (%) of fx, fy, cx, cy of K_estimated against the true K."""
    K, Ke = scenario.camera.K, scenario.camera.K_estimated
    return [float(100.0 * (Ke[i, j] - K[i, j]) / K[i, j])
            for i, j in ((0, 0), (1, 1), (0, 2), (1, 2))]


def prepare_run(task: dict):
    """(perturbed and validated Scenario or None, row with the run's columns filled).

    Deterministic in (seed, index): the worker and, for a run that timed out or crashed, the
    process recording it call this and get the same row. status is 'invalid' (with the reason)
    when no draw validates, else left for the run to set.
    """
    from .scenario import ScenarioError, scenario_from_dict, validate_scenario

    index = task["index"]
    scene = task["scene"]
    rng, run_seed, gen_seed = run_streams(task["seed"], index)
    row = {"index": index, "scene": scene["name"], "run": task["run"], "seed": run_seed,
           "scene_seed": gen_seed if scene["generator"] else None, "tries": 0,
           "status": None, "reason": ""}
    try:
        if scene["generator"]:
            from .generate import generate_scenario

            g = scene["generator"]
            base = generate_scenario(g["spheres"], g["points"], g["obstacles"], gen_seed,
                                     calibration_pct=g["calibration_pct"],
                                     noise_std_px=g["noise_std_px"],
                                     rotation_deg=tuple(g["rotation_deg"]))
        else:
            base = scenario_from_dict(scene["data"], source=scene["source"])
    except ValueError as exc:
        row.update(status="invalid", reason=f"scene: {exc}")
        return None, row
    ranges = task["perturbation"]
    clip = ranges.get("noise_clip_px")
    last = None
    for tries in range(1, task["max_tries"] + 1):
        p = draw_perturbation(rng, ranges)
        s = replace(perturb(base, p, clip), seed=run_seed)
        row.update(_perturbation_columns(s, p, tries))
        try:
            return validate_scenario(s), row
        except ScenarioError as exc:
            last = exc
    row.update(status="invalid", reason=f"no valid perturbation in {task['max_tries']} draws, "
               f"last: {last}")
    return None, row


def _perturbation_columns(s, p: dict, tries: int) -> dict:
    calib = calibration_errors_pct(s)
    return {"tries": tries, "noise_std_px": float(s.camera.noise.std_px),
            "calib_fx_pct": calib[0], "calib_fy_pct": calib[1], "calib_cx_pct": calib[2],
            "calib_cy_pct": calib[3], "calib_error_pct": float(np.max(np.abs(calib))),
            "initial_rotation_deg": float(np.degrees(np.linalg.norm(p["rotvec"]))),
            "initial_translation": float(np.linalg.norm(p["displacement"])),
            # The rotation the plan must make (initial to desired, true poses).
            "turn_deg": float(np.degrees(np.linalg.norm(
                rotvec_from_matrix(s.initial.R.T @ s.desired.R))))}


def resolve(run: str) -> Callable:
    """The run function named 'module:function' (it takes (scenario, seed), returns a dict)."""
    module, _, name = run.partition(":")
    if not module or not name:
        raise ValueError(f"run function must be 'module:function', got {run!r}")
    obj = import_module(module)
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


def execute_task(task: dict) -> dict:
    """Prepare run task['index'], call the run function on it, return its full row.

    An exception of the run function gives status 'error' with the exception text.
    """
    scenario, row = prepare_run(task)
    if scenario is None:
        row["elapsed_s"] = 0.0
        return row
    fn = resolve(task["run_fn"])
    t0 = time.perf_counter()
    try:
        out = fn(scenario, row["seed"])
    except Exception as exc:  # recorded, the campaign goes on
        row.update(status="error", reason=f"{type(exc).__name__}: {exc}",
                   elapsed_s=time.perf_counter() - t0)
        return row
    row["elapsed_s"] = time.perf_counter() - t0
    out = dict(out)
    row["status"] = out.pop("status", "success")
    row["reason"] = out.pop("reason", "")
    row.update(out)
    return row


def failed_row(task: dict, status: str, reason: str, elapsed: float) -> dict:
    """The row of a run that timed out or crashed: its run columns, the status and reason."""
    try:
        _, row = prepare_run(task)
    except Exception as exc:  # noqa: BLE001 - the row must be written whatever happens
        row = {"index": task["index"], "scene": task["scene"]["name"], "run": task["run"],
               "reason": f"(preparing the row raised {type(exc).__name__}: {exc})"}
    row.update(status=status, reason=reason, elapsed_s=elapsed)
    return row


# --- the real run: the whole pipeline ----------------------------------------------------------

def _kinds(violations) -> str:
    return ";".join(sorted({v.get("kind", "?") for v in violations}))


def pipeline_run(scenario, seed: int) -> dict:
    """validate -> estimate -> plan -> track -> baseline (vsplan.pipeline.solve), as a row."""
    from .pipeline import solve

    r = solve(scenario, out_dir=None, seed=seed, progress=None)
    row = {"status": r.status, "reason": r.reason, "total_time_s": r.timings.get("total_s")}
    if r.errors:
        row["stage_errors"] = "; ".join(f"{k}: {v}" for k, v in r.errors.items())
    est = r.estimate
    if est is not None:
        row.update(est_converged=bool(est.converged),
                   est_rotation_error_deg=float(est.rotation_error_deg),
                   est_translation_error=float(est.translation_error))
        row.update(_intrinsics_columns(est, r.scenario.camera.K))
    plan = r.plan
    if plan is not None:
        row.update(plan_status=plan.status, plan_solve_time_s=float(plan.solve_time_s),
                   plan_time_s=r.timings.get("plan_s"),  # plan stage wall time
                   plan_iterations=plan.budget.get("iterations"))  # what decides the verdict
        for kind in MARGIN_KINDS:
            row[f"plan_min_{kind}"] = plan.min_margin.get(kind)
    for prefix, ex in (("track", r.tracking), ("base", r.baseline)):
        if ex is None:
            continue
        d = ex.to_dict()
        row.update({f"{prefix}_success": bool(d["success"]),
                    f"{prefix}_final_translation_error": d["final_translation_error"],
                    f"{prefix}_final_translation_error_relative":
                        d["final_translation_error_relative"],
                    f"{prefix}_final_rotation_error_deg": d["final_rotation_error_deg"],
                    f"{prefix}_final_feature_error_px": d["final_feature_error_px"],
                    f"{prefix}_violations": len(d["violations"]),
                    f"{prefix}_violation_kinds": _kinds(d["violations"]),
                    f"{prefix}_shortfalls": len(d["shortfalls"])})
        for kind in MARGIN_KINDS:
            row[f"{prefix}_min_{kind}"] = d["min_margin"].get(kind)
    return row


K_ENTRIES = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}


def _intrinsics_columns(est, K_true) -> dict:
    """est_intrinsics (fixed | refined | kept: refine fell back to K_estimated), the K the
    later stages believe (est_fx ... px) and its error against the true K (est_fx_error ...)."""
    info = est.intrinsics or {}
    mode = ("fixed" if info.get("mode", "fixed") == "fixed" else
            "refined" if info.get("refined") else "kept")
    row = {"est_intrinsics": mode}
    if est.K is not None:
        K, Kt = np.asarray(est.K, float), np.asarray(K_true, float)
        for n, ij in K_ENTRIES.items():
            row[f"est_{n}"] = float(K[ij])
            row[f"est_{n}_error"] = float(K[ij] - Kt[ij])
    return row


pipeline_run.columns = (
    ["stage_errors", "est_converged", "est_rotation_error_deg", "est_translation_error",
     "est_intrinsics"] + [f"est_{n}{e}" for e in ("", "_error") for n in K_ENTRIES]
    + ["plan_status", "plan_solve_time_s", "plan_time_s", "plan_iterations"]
    + [f"plan_min_{k}" for k in MARGIN_KINDS]
    + [f"{p}_{c}" for p in ("track", "base") for c in
       ("success", "final_translation_error", "final_translation_error_relative",
        "final_rotation_error_deg", "final_feature_error_px", "violations", "violation_kinds",
        "shortfalls")
       + tuple(f"min_{k}" for k in MARGIN_KINDS)]
    + ["total_time_s"]
)


# --- sandboxes: one worker interpreter, one run at a time ----------------------------------------

_HEADER = struct.Struct(">Q")


def _write_msg(fd: int, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


class _Timeout(Exception):
    pass


class _Closed(Exception):
    pass


class _StartFailed(Exception):
    pass


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes:
    chunks, left = [], n
    while left:
        if deadline is not None:
            wait = deadline - time.monotonic()
            if wait <= 0 or not select.select([fd], [], [], wait)[0]:
                raise _Timeout()
        chunk = os.read(fd, min(left, 1 << 20))
        if not chunk:
            raise _Closed()
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _read_msg(fd: int, deadline: float | None = None):
    (n,) = _HEADER.unpack(_read_exact(fd, _HEADER.size, deadline))
    return pickle.loads(_read_exact(fd, n, deadline))


def _worker_main() -> None:
    """Body of a sandbox interpreter: read tasks on stdin, answer on the original stdout."""
    out_fd = os.dup(1)
    os.dup2(2, 1)  # prints of the run (Python or C, e.g. IPOPT) go to stderr, not the protocol
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the campaign's to handle
    parent = os.getppid()

    def watchdog():  # the campaign died without closing our stdin (SIGKILL): do not linger
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(70)

    threading.Thread(target=watchdog, daemon=True).start()
    try:  # imports before 'ready': the per-run timeout must not pay for them
        from . import scenario  # noqa: F401 (numpy, casadi)

        resolve(sys.argv[1])
    except BaseException as exc:  # noqa: BLE001 - reported as every run's error
        _write_msg(out_fd, ("failed", f"{type(exc).__name__}: {exc}"))
        return
    _write_msg(out_fd, ("ready", os.getpid()))
    while True:
        try:
            task = _read_msg(0)
        except _Closed:
            return
        try:
            reply = ("ok", execute_task(task))
        except BaseException as exc:  # noqa: BLE001 - reported to the campaign, which goes on
            tail = "".join(traceback.format_exception(exc)[-3:]).strip().replace("\n", " | ")
            reply = ("error", f"{type(exc).__name__}: {exc} ({tail})")
        _write_msg(out_fd, reply)


def _tail(f, limit: int = 400) -> str:
    try:
        f.flush()
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - 4000))
        text = f.read().decode("utf-8", "replace")
    except (OSError, ValueError):
        return ""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return " | ".join(lines[-3:])[-limit:]


def _signal_name(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with status {code}"


class Sandbox:
    """A worker interpreter (``python -c``, a fresh process like the 'spawn' start method) that
    executes run tasks one at a time; killed and restarted when a run hangs or kills it."""

    def __init__(self, run_fn: str = PIPELINE_RUN):
        self.run_fn = run_fn
        self._proc: subprocess.Popen | None = None
        self._err = None
        self._lock = threading.Lock()

    def _start(self) -> None:
        self._err = tempfile.TemporaryFile()
        env = dict(os.environ)
        # The child imports what this process can (e.g. a test module's run function).
        env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
        env.setdefault("OMP_NUM_THREADS", "1")  # one run per core (docs/design.md §7: faster)
        env.setdefault("MPLBACKEND", "Agg")
        self._proc = subprocess.Popen(
            [sys.executable, "-c", "from vsplan.campaign import _worker_main; _worker_main()",
             self.run_fn],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._err, env=env,
            close_fds=True)
        kind, payload = _read_msg(self._proc.stdout.fileno(), time.monotonic() + STARTUP_TIMEOUT_S)
        if kind != "ready":
            raise _StartFailed(payload)

    def kill(self) -> None:
        """Kill the interpreter now (safe from any thread: a run in it ends as a fault)."""
        proc = self._proc
        if proc is not None and proc.poll() is None:
            try:
                proc.kill()
            except OSError:
                pass

    def _reset(self) -> None:
        """Kill the interpreter and release its pipes (by the thread that uses it)."""
        proc, self._proc = self._proc, None
        err, self._err = self._err, None
        if err is not None:
            err.close()
        if proc is not None:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            for f in (proc.stdin, proc.stdout):
                try:
                    f.close()
                except OSError:
                    pass

    def close(self) -> None:
        """Let an idle interpreter exit (EOF on its stdin), kill it if it does not."""
        with self._lock:
            proc = self._proc
            if proc is not None:
                try:
                    proc.stdin.close()
                    proc.wait(timeout=5)
                except (OSError, subprocess.TimeoutExpired):
                    pass
            self._reset()

    def execute(self, task: dict, timeout: float) -> dict:
        """The row of one run; a hang past timeout (s) or a dead interpreter gives a fault row."""
        with self._lock:
            t0 = time.monotonic()
            stage = "starting the worker"
            try:
                if self._proc is None or self._proc.poll() is not None:
                    self._reset()
                    self._start()
                stage = "running"
                # The child shares this file's offset: its stderr now holds this run's only.
                self._err.seek(0)
                self._err.truncate()
                t0 = time.monotonic()
                _write_msg(self._proc.stdin.fileno(), task)
                kind, payload = _read_msg(self._proc.stdout.fileno(), t0 + timeout)
            except _StartFailed as exc:
                self._reset()
                return failed_row(task, "error", f"the worker could not start: {exc}", 0.0)
            except _Timeout:
                self._reset()
                what = (f"no answer within {timeout:g} s" if stage == "running" else
                        f"the worker did not start within {STARTUP_TIMEOUT_S:g} s")
                return failed_row(task, "timeout", what, time.monotonic() - t0)
            except (_Closed, BrokenPipeError, OSError, EOFError, pickle.UnpicklingError):
                code = self._proc.wait() if self._proc is not None else None
                tail = _tail(self._err) if self._err is not None else ""
                self._reset()
                how = _signal_name(code) if code is not None else "died"
                reason = f"worker {how} while {stage}" + (f": {tail}" if tail else "")
                return failed_row(task, "crashed", reason, time.monotonic() - t0)
            if kind == "ok":
                return payload
            return failed_row(task, "error", payload, time.monotonic() - t0)


# --- executors -----------------------------------------------------------------------------------

def default_workers() -> int:
    """All the cores this process may use."""
    return cores()


def local_rows(tasks: list, workers: int, timeout: float) -> Iterator[dict]:
    """Rows of the tasks in completion order, run by `workers` local sandboxes."""
    if not tasks:
        return
    n = max(1, min(int(workers), len(tasks)))
    sandboxes = [Sandbox(tasks[0]["run_fn"]) for _ in range(n)]
    free: queue.Queue = queue.Queue()
    for sb in sandboxes:
        free.put(sb)

    def one(task):
        sb = free.get()
        try:
            return sb.execute(task, timeout)
        finally:
            free.put(sb)

    pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="vsplan-run")
    futures = [pool.submit(one, t) for t in tasks]
    try:
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        for fut in futures:
            fut.cancel()
        for sb in sandboxes:  # a run in flight is abandoned (it is not in runs.csv)
            sb.kill()
        pool.shutdown(wait=True, cancel_futures=True)
        for sb in sandboxes:
            sb.close()


# Dask workers keep one sandbox per worker thread between tasks (its imports and CasADi caches
# are what makes the second run fast); process-local, created on first use.
_DASK_SANDBOXES: dict = {}
_DASK_LOCK = threading.Lock()


def _dask_run(task: dict, timeout: float) -> dict:
    """A Dask task: execute one run in this worker thread's sandbox."""
    key = (threading.get_ident(), task["run_fn"])
    with _DASK_LOCK:
        sb = _DASK_SANDBOXES.get(key)
        if sb is None:
            sb = _DASK_SANDBOXES[key] = Sandbox(task["run_fn"])
    return sb.execute(task, timeout)


def _dask_close_sandboxes() -> int:
    """Run on every Dask worker at the end: stop its sandboxes; returns how many."""
    with _DASK_LOCK:
        boxes = list(_DASK_SANDBOXES.values())
        _DASK_SANDBOXES.clear()
    for sb in boxes:
        sb.close()
    return len(boxes)


def parse_dask(address: str) -> tuple[str, int | str]:
    """('local', n) for 'local:N', ('remote', address) for 'tcp://HOST:PORT'; ValueError."""
    if address.startswith("local:"):
        try:
            n = int(address[len("local:"):])
        except ValueError:
            n = 0
        if not 1 <= n <= max_workers():
            raise ValueError(f"--dask local:N needs a number of workers 1 <= N <= "
                             f"{max_workers()} ({WORKERS_PER_CORE} per core), got {address!r}")
        return "local", n
    try:
        from urllib.parse import urlsplit

        url = urlsplit(address)
        url.port  # noqa: B018 - raises ValueError for a port out of 0-65535
    except ValueError:
        url = None
    if "://" not in address or url is None or not url.hostname:
        raise ValueError(f"--dask must be tcp://HOST:PORT (a scheduler) or local:N, got "
                         f"{address!r}")
    return "remote", address


def dask_rows(tasks: list, address: str, timeout: float) -> Iterator[dict]:
    """Rows of the tasks in completion order, run on a Dask cluster (or a loopback LocalCluster)."""
    try:
        from distributed import Client, LocalCluster, as_completed as dask_completed
    except ImportError:
        raise CampaignError("--dask needs dask.distributed: pip install 'vsplan[dask]'") from None
    kind, arg = parse_dask(address)
    if not tasks:
        return
    cluster = None
    if kind == "local":
        cluster = LocalCluster(n_workers=arg, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(arg, timeout=30)
        except (OSError, ValueError) as exc:  # no scheduler there, or a scheme Dask lacks
            raise CampaignError(f"--dask {arg}: cannot connect to the scheduler: {exc}") from None
    futures = {}
    try:
        for t in tasks:
            fut = client.submit(_dask_run, t, timeout, pure=False, retries=0,
                                key=f"vsplan-run-{t['index']}-{os.urandom(4).hex()}")
            futures[fut.key] = (fut, t)
        for fut in dask_completed([f for f, _ in futures.values()]):
            task = futures[fut.key][1]
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the Dask worker died
                row = failed_row(task, "crashed", f"dask: {type(exc).__name__}: {exc}", 0.0)
            fut.release()
            yield row
    finally:
        for fut, _ in futures.values():
            fut.cancel()
        try:
            client.run(_dask_close_sandboxes)
        except Exception:  # noqa: BLE001 - best effort at shutdown
            pass
        client.close()
        if cluster is not None:
            cluster.close()


# --- runs.csv ------------------------------------------------------------------------------------

def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isfinite(v):
            return repr(v)
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return " ".join(str(v).split())  # one physical line per row: no newlines inside a cell


def _value(text: str):
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    try:
        return int(text) if text.lstrip("-").isdigit() else float(text)
    except ValueError:
        return text


def read_runs(path) -> tuple[list[str], list[dict]]:
    """(header, rows) of a runs.csv, values typed (int, float, bool, str; '' -> None).

    A torn last line (no newline: the campaign died while writing it) is ignored.
    """
    try:
        data = Path(path).read_bytes()
        if data and not data.endswith(b"\n"):
            # cut on bytes before decoding: a torn line may end inside a UTF-8 character
            data = data[: data.rfind(b"\n") + 1]
        text = data.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CampaignError(f"{path}: cannot read the runs: "
                            f"{getattr(exc, 'strerror', None) or exc}") from None
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader, None)
        if header is None:
            return [], []
        rows = []
        for line in reader:
            if len(line) != len(header):
                raise CampaignError(f"{path}: line {reader.line_num}: a row has {len(line)} "
                                    f"fields, the header {len(header)}")
            rows.append({k: _value(v) for k, v in zip(header, line)})
    except csv.Error as exc:  # e.g. a field over csv's limit of 128 KiB
        raise CampaignError(f"{path}: line {reader.line_num}: not a runs.csv row ({exc})") from None
    return header, rows


def _recorded(path, rows: list, total: int) -> set:
    """The run indices of a runs.csv's rows, each a run of this campaign (0 <= index <
    total) recorded once; CampaignError otherwise (a duplicate would count twice in the
    summary)."""
    done: set = set()
    for k, r in enumerate(rows):
        i = r.get("index")
        if not (isinstance(i, int) and not isinstance(i, bool) and 0 <= i < total):
            raise CampaignError(f"{path}: row {k + 1}: index {i!r} is not a run of this "
                                f"campaign (0 to {total - 1})")
        if i in done:
            raise CampaignError(f"{path}: row {k + 1}: run {i} is recorded twice")
        done.add(i)
    return done


def _has_runs(path) -> bool:
    """Whether a runs.csv holds at least one run (an unreadable one counts as holding runs)."""
    try:
        return bool(read_runs(path)[1])
    except (OSError, ValueError):
        return True


class RunLog:
    """runs.csv opened for appending: the header once, then one fsync'ed line per finished run."""

    def __init__(self, path, columns: list[str]):
        self.path = Path(path)
        self.columns = list(columns)
        if self.path.exists():
            with open(self.path, "rb+") as f:  # drop a torn last line before appending
                data = f.read()
                if data and not data.endswith(b"\n"):
                    f.truncate(data.rfind(b"\n") + 1)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._f = open(self.path, "a", encoding="utf-8", newline="")
        self._w = csv.writer(self._f, lineterminator="\n")
        if new:
            self._w.writerow(self.columns)
            self._sync()

    def _sync(self) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())

    def write(self, row: dict) -> None:
        self._w.writerow([_cell(row.get(c)) for c in self.columns])
        self._sync()

    def close(self) -> None:
        self._f.close()


# --- progress ------------------------------------------------------------------------------------

def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (
        f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


class Progress:
    """'campaign: 37/400 runs (9 %), 30 success, 2 faults, ETA 12m30s' on a stream (stderr).

    On a terminal the line is redrawn in place; otherwise a line is printed every 5 % of the
    runs or 30 s, and at the end.
    """

    def __init__(self, total: int, done: int, stream=None, label: str = "campaign"):
        self.total, self.done, self.start_done = total, done, done
        self.success = self.failed = self.faults = 0
        self.stream = stream if stream is not None else sys.stderr
        self.label = label
        self.t0 = self._last = time.monotonic()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._every = max(1, total // 20)

    def line(self) -> str:
        new = self.done - self.start_done
        rate = new / max(time.monotonic() - self.t0, 1e-9)
        eta = (self.total - self.done) / rate if new else math.inf
        pct = 100 * self.done / self.total if self.total else 100
        return (f"{self.label}: {self.done}/{self.total} runs ({pct:.0f} %), {self.success} "
                f"success, {self.failed} failed, {self.faults} faults, "
                + ("done" if self.done >= self.total else f"ETA {_duration(eta)}"))

    def update(self, row: dict) -> None:
        self.done += 1
        st = row.get("status")
        if st == "success":
            self.success += 1
        elif st in FAULT_STATUSES:
            self.faults += 1
        else:
            self.failed += 1
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K")
            if self.done >= self.total:
                self.stream.write("\n")
        elif self.done >= self.total or self.done % self._every == 0 or now - self._last > 30:
            self.stream.write(self.line() + "\n")
            self._last = now
        self.stream.flush()


# --- the campaign --------------------------------------------------------------------------------

def make_tasks(c: Campaign, run_fn: str) -> list[dict]:
    """One picklable task per run index (what a worker needs: no file access)."""
    tasks, index = [], 0
    for sc in c.scenes:
        scene = {"name": sc.name, "data": sc.data, "generator": sc.generator, "source": sc.source}
        for k in range(sc.runs):
            tasks.append({"index": index, "run": k, "scene": scene, "seed": c.seed,
                          "perturbation": c.perturbation, "max_tries": c.max_tries,
                          "run_fn": run_fn})
            index += 1
    return tasks


def columns_of(run_fn: str) -> list[str]:
    """RUN_COLUMNS then the run function's `columns` attribute (its row keys)."""
    fn = resolve(run_fn)
    extra = [c for c in getattr(fn, "columns", ()) if c not in RUN_COLUMNS]
    return RUN_COLUMNS + extra


@dataclass(frozen=True)
class CampaignResult:
    """What a campaign call did: rows recorded in total, rows run now, completeness, files."""

    out_dir: str
    total: int
    recorded: int
    ran: int
    complete: bool
    summary: dict = field(repr=False)
    files: tuple = ()


def _manifest(c: Campaign, run_fn: str, columns: list[str]) -> dict:
    return {"vsplan_version": __version__, "name": c.name, "description": c.description,
            "spec": c.source, "run_function": run_fn, "columns": columns,
            "total_runs": c.total, "timeout_s": c.timeout_s, "identity": c.identity()}


def run_campaign(c: Campaign, out_dir, *, workers: int | None = None, dask: str | None = None,
                 resume: bool = False, timeout: float | None = None,
                 run_fn: str = PIPELINE_RUN, progress=None, figures: bool = True,
                 limit: int | None = None) -> CampaignResult:
    """Run (or resume) a campaign into out_dir; returns what was recorded.

    workers: local sandboxes (default all cores); dask: 'tcp://HOST:PORT' or 'local:N' instead;
    timeout: per-run limit (s, default the spec's); run_fn: 'module:function' (scenario, seed)
    -> dict, default the whole pipeline; progress: a stream for the progress line (default
    stderr, False for none); limit: run at most this many of the missing runs (then stop, as
    an interruption would). The row of a run is RUN_COLUMNS and the keys its run function
    lists in its ``columns`` attribute (other keys are not written). CampaignError for an OUT
    that holds another campaign, or holds runs and resume is False.
    """
    from .results import json_text
    from .scenario import write_text_atomic

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    columns = columns_of(run_fn)
    manifest = _manifest(c, run_fn, columns)
    runs_csv, man_path = out / "runs.csv", out / "campaign.json"
    done: set = set()
    if runs_csv.exists() and runs_csv.stat().st_size > 0 and not resume and not _has_runs(runs_csv):
        # a header and no run (a campaign that stopped before its first, e.g. an unreachable
        # --dask scheduler): nothing to continue, so a corrected rerun starts afresh
        runs_csv.unlink()
    if runs_csv.exists() and runs_csv.stat().st_size > 0:
        if not resume:
            raise CampaignError(f"{runs_csv} exists: continue it with --resume, or choose "
                                "another output directory")
        try:
            old = json.loads(man_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise CampaignError(f"{man_path} is missing or unreadable: cannot check that "
                                f"{runs_csv} belongs to this campaign") from None
        runs_msg = _runs_differ(old.get("identity") or {}, json.loads(json.dumps(manifest["identity"])))
        if runs_msg:
            raise CampaignError(f"{out} {runs_msg}")
        if old.get("columns") != columns and old.get("identity") == json.loads(
                json.dumps(manifest["identity"])):
            # the same campaign, recorded by a vsplan with other runs.csv columns
            changed = sorted(set(columns) ^ set(old.get("columns") or []))
            raise CampaignError(f"{runs_csv} was written by a vsplan version with other "
                                f"columns ({', '.join(changed) or 'their order'}): resume it "
                                "with that version, or use another output directory")
        for key in ("identity", "run_function", "columns"):
            if old.get(key) != json.loads(json.dumps(manifest[key])):
                raise CampaignError(f"{out} holds another campaign ({key} differs from this "
                                    "spec's): use another output directory")
        header, rows = read_runs(runs_csv)
        if header != columns:
            raise CampaignError(f"{runs_csv}: header differs from this campaign's columns")
        done = _recorded(runs_csv, rows, c.total)
    write_text_atomic(man_path, json_text(manifest))
    tasks = [t for t in make_tasks(c, run_fn) if t["index"] not in done]
    if limit is not None:
        tasks = tasks[: max(0, int(limit))]
    per_run = float(timeout if timeout is not None else c.timeout_s)
    log = RunLog(runs_csv, columns)
    bar = None if progress is False else Progress(c.total, len(done), progress, c.name)
    ran = 0
    rows = (dask_rows(tasks, dask, per_run) if dask else
            local_rows(tasks, workers or default_workers(), per_run))
    try:
        for row in rows:
            if row["index"] in done:  # cannot happen; never write a duplicate
                continue
            log.write(row)
            done.add(row["index"])
            ran += 1
            if bar is not None:
                bar.update(row)
    finally:
        rows.close()  # now, not at garbage collection: stop the workers (e.g. on Ctrl-C)
        log.close()
    _, rows = read_runs(runs_csv)
    summary = summarize(c, rows)
    write_text_atomic(out / "summary.json", json_text(summary))
    files = ["campaign.json", "runs.csv", "summary.json"]
    if figures:
        files += [f"figures/{p.name}" for p in write_figures(rows, out / "figures")]
    return CampaignResult(str(out), c.total, len(rows), ran, len(rows) >= c.total, summary,
                          tuple(files))


# --- summary -------------------------------------------------------------------------------------

Z95 = 1.959963984540054  # standard normal quantile 0.975


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float] | None:
    """Wilson score interval of a proportion k/n (95 % for the default z); None for n = 0."""
    if n <= 0:
        return None
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # the ends are exactly 0 (k = 0) and 1 (k = n); rounding would leave 1e-17 off
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    return lo, (1.0 if k == n else min(1.0, centre + half))


def _numbers(rows, key) -> np.ndarray:
    vals = [r.get(key) for r in rows]
    return np.array([float(v) for v in vals if isinstance(v, (int, float))
                     and not isinstance(v, bool) and math.isfinite(float(v))])


def percentiles(values) -> dict:
    """n, mean, p5, p50, p95, max of finite values (None when there are none)."""
    v = np.asarray(values, float)
    if v.size == 0:
        return {"n": 0, "mean": None, "p5": None, "p50": None, "p95": None, "max": None}
    p5, p50, p95 = np.percentile(v, [5, 50, 95])
    return {"n": int(v.size), "mean": float(v.mean()), "p5": float(p5), "p50": float(p50),
            "p95": float(p95), "max": float(v.max())}


def _rate(k: int, n: int) -> dict:
    ci = wilson_interval(k, n)
    return {"n": n, "count": k, "rate": k / n if n else None,
            "ci95": list(ci) if ci is not None else None}


def _violations(rows, prefix: str) -> dict:
    ran = [r for r in rows if isinstance(r.get(f"{prefix}_violations"), int)]
    out = _rate(sum(r[f"{prefix}_violations"] > 0 for r in ran), len(ran))
    kinds: dict = {}
    for r in ran:
        for kind in filter(None, str(r.get(f"{prefix}_violation_kinds") or "").split(";")):
            kinds[kind] = kinds.get(kind, 0) + 1
    out["by_kind"] = {k: _rate(v, len(ran)) for k, v in sorted(kinds.items())}
    # runs that kept every margin >= 0 but ate into a required one (0 <= margin < required)
    out["shortfalls"] = _rate(sum((r.get(f"{prefix}_shortfalls") or 0) > 0 for r in ran), len(ran))
    return out


def _stats(rows: list[dict]) -> dict:
    counts: dict = {}
    for r in rows:
        counts[r.get("status")] = counts.get(r.get("status"), 0) + 1
    n = len(rows)
    both = [r for r in rows if isinstance(r.get("track_violations"), int)
            and isinstance(r.get("base_violations"), int)]
    est = [r for r in rows if isinstance(r.get("est_converged"), bool)]
    conv = [r for r in est if r["est_converged"]]
    return {
        "runs": n,
        "status_counts": dict(sorted(counts.items(), key=lambda kv: str(kv[0]))),
        "success": _rate(counts.get("success", 0), n),
        "faults": _rate(sum(counts.get(s, 0) for s in FAULT_STATUSES), n),
        # errors of converged estimates (a failed one's pose is the rejected local minimum)
        "estimation": {"converged": _rate(len(conv), len(est)),
                       "rotation_error_deg": percentiles(_numbers(conv, "est_rotation_error_deg")),
                       "translation_error": percentiles(_numbers(conv, "est_translation_error")),
                       # |believed K - true K| (px) of converged estimates, and how often
                       # refine replaced K_estimated
                       "intrinsics_refined": _rate(sum(r.get("est_intrinsics") == "refined"
                                                       for r in conv), len(conv)),
                       "intrinsics_abs_error_px": {n: percentiles(np.abs(_numbers(
                           conv, f"est_{n}_error"))) for n in K_ENTRIES}},
        "plan_solve_time_s": percentiles(_numbers(rows, "plan_solve_time_s")),
        "run_time_s": percentiles(_numbers(rows, "elapsed_s")),
        "tracking": {k: percentiles(_numbers(rows, f"track_{k}")) for k in
                     ("final_translation_error", "final_translation_error_relative",
                      "final_rotation_error_deg", "final_feature_error_px")},
        "baseline": {k: percentiles(_numbers(rows, f"base_{k}")) for k in
                     ("final_translation_error", "final_translation_error_relative",
                      "final_rotation_error_deg", "final_feature_error_px")},
        "violations": {
            "vsplan": _violations(rows, "track"),
            "baseline": _violations(rows, "base"),
            # the same runs for both (the baseline also runs when planning failed)
            "paired": {"n": len(both),
                       "vsplan": sum(r["track_violations"] > 0 for r in both),
                       "baseline": sum(r["base_violations"] > 0 for r in both)},
        },
    }


def summarize(c: Campaign, rows: list[dict]) -> dict:
    """summary.json: per scene and overall statistics of the recorded rows."""
    rows = sorted(rows, key=lambda r: r["index"])
    return {
        "campaign": c.name, "spec": c.source, "seed": c.seed, "vsplan_version": __version__,
        "runs_total": c.total, "runs_recorded": len(rows), "complete": len(rows) >= c.total,
        "perturbation": {k: list(v) if isinstance(v, tuple) else v
                         for k, v in c.perturbation.items()},
        "notes": ("success: status 'success' (plan found and verified, executed without "
                  "violating any constraint of the true scene, settled). violations.vsplan: "
                  "runs whose tracking ran (a plan was found) with >= 1 violation; "
                  "violations.baseline: runs whose plain IBVS ran with >= 1 violation; "
                  "ci95: Wilson score interval."),
        "overall": _stats(rows),
        "scenes": {sc.name: _stats([r for r in rows if r.get("scene") == sc.name])
                   for sc in c.scenes},
    }


# --- figures ------------------------------------------------------------------------------------

def _binned_success(rows, key: str, bins: int = 6):
    x = np.array([float(r[key]) if isinstance(r.get(key), (int, float)) else np.nan for r in rows])
    ok = np.array([r.get("status") == "success" for r in rows])
    keep = np.isfinite(x)
    x, ok = x[keep], ok[keep]
    if x.size == 0:
        return None
    lo, hi = float(x.min()), float(x.max())
    if hi - lo < 1e-12:
        pad = 1e-3 * max(abs(lo), 1.0)
        edges = np.array([lo - pad, hi + pad])
    else:
        edges = np.linspace(lo, hi, bins + 1)
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    centres, rate, err_lo, err_hi, counts = [], [], [], [], []
    for b in range(len(edges) - 1):
        sel = idx == b
        n = int(sel.sum())
        if n == 0:
            continue
        k = int(ok[sel].sum())
        lo_ci, hi_ci = wilson_interval(k, n)
        centres.append(float(x[sel].mean()))
        rate.append(k / n)
        err_lo.append(max(0.0, k / n - lo_ci))  # >= 0: the clipped ends round to 1 - 1e-16
        err_hi.append(max(0.0, hi_ci - k / n))
        counts.append(n)
    return np.array(centres), np.array(rate), np.array([err_lo, err_hi]), counts


def write_figures(rows: list[dict], fig_dir) -> list[Path]:
    """Success vs calibration error and vs noise, histograms of errors and times (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    scenes = list(dict.fromkeys(r.get("scene") for r in rows))
    written = []

    def save(fig, name):
        path = fig_dir / name
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".png", dir=fig_dir)
        os.close(fd)
        fig.savefig(tmp, dpi=110)
        plt.close(fig)
        os.replace(tmp, path)
        written.append(path)

    for key, label, name in (("calib_error_pct", "largest intrinsic error |dK/K| (%)",
                              "success_vs_calibration.png"),
                             ("noise_std_px", "image noise std (px)", "success_vs_noise.png")):
        fig, ax = plt.subplots(figsize=(6, 4))
        for sc in scenes:
            got = _binned_success([r for r in rows if r.get("scene") == sc], key)
            if got is None:
                continue
            x, rate, err, counts = got
            ax.errorbar(x, 100 * rate, yerr=100 * err, marker="o", capsize=3, label=str(sc))
        ax.set_xlabel(label)
        ax.set_ylabel("success rate (%), Wilson 95 % interval")
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        fig.tight_layout()
        save(fig, name)

    turns = _numbers(rows, "turn_deg")
    if turns.size and float(turns.max() - turns.min()) > 1.0:
        # Rotation sweep (scenarios/campaigns/rotation_sweep.yaml): success rate and plan time
        # against the rotation the plan must make, all scenes pooled.
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
        got = _binned_success(rows, "turn_deg", bins=6)
        if got is not None:
            x, rate, err, counts = got
            a1.errorbar(x, 100 * rate, yerr=100 * err, marker="o", capsize=3)
        a1.set_xlabel("rotation from the initial to the desired pose (deg)")
        a1.set_ylabel("success rate (%), Wilson 95 % interval")
        a1.set_ylim(-5, 105)
        a1.grid(alpha=0.3)
        tx = np.array([float(r["turn_deg"]) if isinstance(r.get("turn_deg"), (int, float)) else np.nan
                       for r in rows])
        ty = np.array([float(r["plan_solve_time_s"]) if isinstance(r.get("plan_solve_time_s"), (int, float))
                       else np.nan for r in rows])
        keep = np.isfinite(tx) & np.isfinite(ty)
        a2.plot(tx[keep], ty[keep], "o", alpha=0.5)
        a2.set_xlabel("rotation from the initial to the desired pose (deg)")
        a2.set_ylabel("plan solve time (s), every solve (0: straight line, no solve)")
        a2.grid(alpha=0.3)
        fig.tight_layout()
        save(fig, "success_vs_rotation.png")

    panels = {
        "hist_estimation_errors.png": [
            ("est_rotation_error_deg", "rotation error of F* in F° (deg)"),
            ("est_translation_error", "translation error of F* in F°")],
        "hist_final_errors.png": [
            ("track_final_rotation_error_deg", "vsplan final rotation error (deg)"),
            ("track_final_translation_error", "vsplan final translation error"),
            ("base_final_rotation_error_deg", "baseline final rotation error (deg)"),
            ("base_final_translation_error", "baseline final translation error")],
        "hist_times.png": [("plan_solve_time_s", "plan solve time (s)"),
                           ("elapsed_s", "run time (s)")],
    }
    for name, keys in panels.items():
        fig, axes = plt.subplots(1, len(keys), figsize=(3.4 * len(keys), 3.2), squeeze=False)
        for ax, (key, label) in zip(axes[0], keys):
            pooled = _numbers(rows, key)
            if pooled.size:
                # Shared bins up to the 99th percentile, so that one outlier does not squeeze
                # the distribution into a bar; what lies beyond is counted in the label.
                top = float(np.percentile(pooled, 99))
                top = top if top > pooled.min() else float(pooled.max()) + 1e-9
                edges = np.linspace(min(0.0, float(pooled.min())), top, 21)
                beyond = int(np.sum(pooled > top))
                if beyond:
                    label += f"\n({beyond} run{'s' if beyond > 1 else ''} > {top:.3g} not shown)"
                for sc in scenes:
                    v = _numbers([r for r in rows if r.get("scene") == sc], key)
                    if v.size:
                        ax.hist(v[v <= top], bins=edges, alpha=0.6, label=str(sc))
            ax.set_xlabel(label, fontsize=8)
            ax.set_ylabel("runs", fontsize=8)
            ax.tick_params(labelsize=7)
        if axes[0][0].get_legend_handles_labels()[0]:
            axes[0][0].legend(fontsize=6)
        fig.tight_layout()
        save(fig, name)
    return written
