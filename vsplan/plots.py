"""Figures of a solved scenario, drawn from the saved outputs alone (docs/design.md §5, issue #7).

``write_figures(OUT)`` reads OUT/result.json (which carries the scenario itself), plan.csv,
tracking.csv and baseline.csv, and writes OUT/figures/<name>.<fmt> for each of ``FIGURES``
whose data the job produced; `vsplan solve` and `vsplan plot OUT` call it alike. Nothing is
re-solved: planned features and margins are the planner's own functions evaluated at the saved
poses. Units are those of the files: world-frame lengths, pixels with (0, 0) at the top-left
corner and v down, margins in their report units, time in s.

Everything is drawn on ``matplotlib.figure.Figure`` objects with the Agg canvas: no pyplot,
no global backend switch. The list of figures and the colour rules: docs/design.md §14.
"""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from dataclasses import replace, dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .camera import normalized_from_pixel, pixel_from_normalized
from .constraints import box_vertices
from .features import sphere_ellipse
from .geometry import (Pose, PoseView, camera_from_parent, camera_from_parent_arrays,
                       compose_arrays, first_non_rotation)
from .imaging import ellipse_boundary, pixel_ellipse_from_normalized, pixel_error_matrix
from . import FIGURE_FORMATS as FORMATS
from .results import Table, replace_dir
from .scenario import Scenario, ScenarioError, scenario_from_dict
from .stopping import register_scratch, release_scratch
from .target import features_from_centers

DPI = 110
FIGURES = {  # name -> size in inches (PNG size = size * DPI pixels)
    "scene": (16.0, 8.0),
    "view_initial": (8.0, 7.0),
    "view_desired": (8.0, 7.0),
    "image_trajectories": (8.0, 7.5),
    "image_baseline": (8.0, 7.5),
    "margins_plan": (9.0, 8.5),
    "margins_execution": (13.0, 9.0),
    "errors_velocities": (12.0, 8.0),
    "joints": (12.0, 9.0),
}
ANIMATIONS = ("animation", "animation_baseline")
DETECTIONS = ("detections_initial", "detections_desired")  # with images (issue #14)
ANIMATION_FRAMES = 40  # at most, evenly spaced over the run
ANIMATION_FPS = 10
ANIMATION_DPI = 70

# Tableau colours without red (reserved for violations) and grey (obstacles).
_ENTITY_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf",
                  "#bcbd22", "#393b79", "#637939", "#8c6d31", "#7b4173")
VIOLATION = "#d62728"
OBSTACLE = "0.45"
PATH_STYLES = {  # run -> (label, line kwargs) of the camera paths in the 3-D scene
    "plan": ("planned path", {"color": "black", "linestyle": "--", "linewidth": 1.6}),
    "tracking": ("executed path", {"color": "black", "linestyle": "-", "linewidth": 1.2}),
    "baseline": ("plain IBVS (baseline)", {"color": "0.5", "linestyle": "-.", "linewidth": 1.4}),
}
KIND_ORDER = ("depth", "fov", "occlusion", "occlusion_eq19", "collision", "visibility")
KIND_TITLES = {"depth": "depth", "fov": "field of view", "occlusion": "occlusion (cone gap)",
               "occlusion_eq19": "point occlusion (eq 19)", "collision": "collision clearance",
               "visibility": "obstacle / line-of-sight clearance"}
_MARGIN_KEYS = {"depth": "depth", "fov": "image_px", "occlusion": "occlusion_deg",
                "collision": "clearance", "visibility": "visibility"}


JOINT_FILES = {"plan": "plan_joints.csv", "tracking": "joints.csv",
               "baseline": "baseline_joints.csv"}


class OutputsError(ValueError):
    """OUT does not hold what the figures need; the message is one line naming the file."""


def entity_color(index: int) -> str:
    """The colour of target entity `index` (entity order: spheres, then points) everywhere."""
    return _ENTITY_COLORS[index % len(_ENTITY_COLORS)]


# --- the saved outputs ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Run:
    """One executed run as saved in tracking.csv / baseline.csv (see vsplan.results)."""

    name: str  # tracking | baseline
    t: np.ndarray  # (n,) s
    w: np.ndarray  # (n,) path parameter (nan in the baseline)
    R: np.ndarray  # (n, 3, 3) true camera orientation in the world
    tvec: np.ndarray  # (n, 3) true camera centre in the world
    twist: np.ndarray  # (n, 6) commanded (v, w), camera frame, length/s and rad/s
    s_meas: np.ndarray  # (n, m) measured features (normalized, K_estimated)
    s_ref: np.ndarray  # (n, m) reference of the controller
    phase: tuple  # (n,) track | regulate | ibvs
    summary: dict = field(repr=False)  # the result.json section (violations, lost, ...)
    margins: dict = field(default_factory=dict, repr=False)  # kind -> (n,) margin_<kind> column

    @property
    def poses(self) -> list[PoseView]:
        """The camera poses of the run (rows checked by the loader)."""
        return list(map(PoseView, self.R, self.tvec))

    @property
    def violations(self) -> list[dict]:
        return list(self.summary.get("violations") or [])


@dataclass(frozen=True)
class Outputs:
    """What `vsplan solve` wrote to OUT, loaded for plotting."""

    out_dir: Path
    result: dict = field(repr=False)  # result.json
    scenario: Scenario = field(repr=False)
    est_initial: Pose | None  # estimated F° in the world (the plan's frame)
    est_desired: Pose | None
    s_star: np.ndarray | None  # the servo's desired features (normalized)
    plan_w: np.ndarray | None  # (k,) from plan.csv
    plan_R: np.ndarray | None  # (k, 3, 3) planned camera orientations in F° at plan_w
    plan_t: np.ndarray | None  # (k, 3) planned camera centres in F°
    tracking: Run | None
    baseline: Run | None
    #: with a robot: 'plan' -> (w, q) of plan_joints.csv, 'tracking' / 'baseline' -> (t, q, dq)
    #: of joints.csv / baseline_joints.csv (rad, rad/s)
    joints: dict = field(default_factory=dict, repr=False)

    @property
    def units(self) -> str:
        return self.scenario.units

    @cached_property
    def plan_world(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(R (k, 3, 3), t (k, 3)): the planned camera poses in the world, estimated F°
        composed with the plan."""
        if self.plan_R is None or self.est_initial is None:
            return None
        return compose_arrays(self.est_initial.R, self.est_initial.t, self.plan_R, self.plan_t)

    @cached_property
    def plan_features(self) -> np.ndarray | None:
        """(k, m) planned features s_p(w) (the planning model: targets seen from est. F°)."""
        if self.plan_R is None or self.est_initial is None:
            return None
        tgt = self.scenario.target
        C0 = camera_from_parent(self.est_initial, tgt.centers)  # entity centres in F°
        return features_from_centers(tgt, camera_from_parent_arrays(self.plan_R, self.plan_t, C0))

    @cached_property
    def plan_margins(self):
        """(rows, required, M (n_rows, k)) of the plan's poses, planning model (K_estimated)."""
        if self.plan_R is None or self.est_initial is None or self.est_desired is None:
            return None
        from .planner import pose_margins, problem_from_scenario

        problem = problem_from_scenario(self.scenario, self.est_initial, self.est_desired)
        rows, required, M = pose_margins(problem, list(map(PoseView, self.plan_R, self.plan_t)))
        return ([r.name for r in rows], [r.kind for r in rows], required, M)

    @cached_property
    def run_margins(self) -> dict:
        """run name -> (names, kinds, required, M (n_rows, n)) against the true scene."""
        from .servo import check_execution

        out = {}
        for run in (self.tracking, self.baseline):
            if run is not None and len(run.t):
                chk = check_execution(self.scenario, run.t, list(map(PoseView, run.R, run.tvec)))
                out[run.name] = (list(chk.names), list(chk.kinds), chk.required, chk.margins)
        return out


def _read_csv(path: Path, tables: dict | None = None) -> tuple[list[str], object]:
    """(header, data rows) of a CSV file; its results.Table when `tables` has it (the numbers
    the file was written from: the same to the last digit, without parsing them back)."""
    table = (tables or {}).get(path.name)
    if table is not None:
        return list(table.header), table
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise OutputsError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not rows:
        raise OutputsError(f"{path}: empty file")
    return rows[0], rows[1:]


def _columns(path: Path, header: list[str], rows, names: list[str]) -> np.ndarray:
    missing = [n for n in names if n not in header]
    if missing:
        raise OutputsError(f"{path}: missing column(s) {', '.join(missing)}")
    idx = [header.index(n) for n in names]
    if isinstance(rows, Table):
        return rows.values[:, idx]
    try:
        values = [[float(r[i]) for i in idx] for r in rows]
        return np.array(values, dtype=float).reshape(-1, len(idx))
    except (ValueError, IndexError):
        raise OutputsError(f"{path}: a row is malformed (not a number, or too short)") from None


def _check_poses(path: Path, R: np.ndarray, t: np.ndarray) -> None:
    """OutputsError naming the first data row of a file whose pose (R (k, 3, 3), t (k, 3))
    is not one: one vectorised pass over all rows, then Pose says what is wrong with it."""
    bad = [k for k in (first_non_rotation(R),
                       next(iter(np.flatnonzero(~np.isfinite(t).all(axis=1))), None))
           if k is not None]
    if bad:
        try:
            Pose(R[min(bad)], t[min(bad)])
        except ValueError as exc:
            raise OutputsError(f"{path}: data row {min(bad) + 1}: {exc}") from None


def _load_run(path: Path, name: str, m: int, summary: dict, tables: dict | None = None) -> Run:
    header, rows = _read_csv(path, tables)
    pose = _columns(path, header, rows, ["t", "w", "tx", "ty", "tz"]
                    + [f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)])
    twist = _columns(path, header, rows, ["vx", "vy", "vz", "wx", "wy", "wz"])
    s_meas = _columns(path, header, rows, [f"s{k}_meas" for k in range(m)])
    s_ref = _columns(path, header, rows, [f"s{k}_plan" for k in range(m)])
    if "phase" not in header:
        raise OutputsError(f"{path}: missing column phase")
    phase = rows.text if isinstance(rows, Table) else tuple(r[header.index("phase")] for r in rows)
    bad_t = np.flatnonzero(~np.isfinite(pose[:, 0]))
    if bad_t.size:
        raise OutputsError(f"{path}: data row {bad_t[0] + 1}: t must be a finite number")
    Rs = pose[:, 5:].reshape(-1, 3, 3)
    _check_poses(path, Rs, pose[:, 2:5])
    kinds = [h[len("margin_"):] for h in header if h.startswith("margin_")]
    M = _columns(path, header, rows, [f"margin_{kind}" for kind in kinds])
    return Run(name, pose[:, 0], pose[:, 1], Rs, pose[:, 2:5], twist, s_meas, s_ref, phase,
               summary, {kind: M[:, i] for i, kind in enumerate(kinds)})


def _load_joints(path: Path, tables: dict | None = None) -> tuple:
    """(w or t, q (k, n)[, dq (k, n)]) of plan_joints.csv / joints.csv (results.joints_table)
    or of a joint plan's plan.csv (its q1..qn)."""
    header, rows = _read_csv(path, tables)
    n = sum(h.startswith("q") and h[1:].isdigit() for h in header)
    x = _columns(path, header, rows, [header[0]])[:, 0]
    q = _columns(path, header, rows, [f"q{i + 1}" for i in range(n)])
    if "dq1" not in header:
        return x, q
    return x, q, _columns(path, header, rows, [f"dq{i + 1}" for i in range(n)])


def _pose(d: dict | None) -> Pose | None:
    if not d or d.get("R") is None or d.get("t") is None:
        return None
    return Pose(np.array(d["R"], float), np.array(d["t"], float))


def load_outputs(out_dir, tables: dict | None = None, scenario=None) -> Outputs:
    """Load OUT/result.json and the CSV files it lists; OutputsError (one line) if unusable.

    tables: name -> results.Table of CSV files just written from them (results.csv_tables;
    `vsplan solve` passes them on to the report): their numbers instead of parsing the files.
    scenario: the validated Scenario that result.json's scenario.data was written from (`vsplan
    solve` again), instead of validating that data a second time."""
    out = Path(out_dir)
    if not out.is_dir():
        raise OutputsError(f"{out}: no such directory")
    rj = out / "result.json"
    if not rj.is_file():
        raise OutputsError(f"{out}: no result.json (write it with: vsplan solve SCENARIO -o {out})")
    try:
        js = json.loads(rj.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise OutputsError(f"{rj}: not readable JSON: {exc}") from None
    if not isinstance(js, dict):
        raise OutputsError(f"{rj}: not a vsplan result (expected a JSON object)")
    for key in ("scenario", "estimation", "plan", "tracking", "baseline", "desired_features",
                "robot"):
        if js.get(key) is not None and not isinstance(js[key], dict):
            raise OutputsError(f"{rj}: {key}: expected a JSON object, got {type(js[key]).__name__}")
    if not isinstance(js.get("files") or [], list) or not all(
            isinstance(f, str) for f in js.get("files") or []):
        raise OutputsError(f"{rj}: files: expected a list of file names")
    data = (js.get("scenario") or {}).get("data")
    if not isinstance(data, dict):
        raise OutputsError(f"{rj}: no scenario data (written by an older vsplan; solve again)")
    try:
        scenario = scenario if scenario is not None else scenario_from_dict(data, source=str(rj))
    except ScenarioError as exc:
        raise OutputsError(f"{rj}: scenario.data: {exc}") from None
    files = list(js.get("files") or [])
    for name in files:
        if not (out / name).is_file():
            raise OutputsError(f"{out}: {name} is listed in result.json but missing")
    try:  # hand-edited or foreign numbers: one line naming the part, never a traceback
        return _load_parts(out, js, scenario, files, tables)
    except OutputsError:
        raise
    except (ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
        raise OutputsError(f"{rj}: malformed saved outputs ({type(exc).__name__}: {exc})") from None


def _load_parts(out: Path, js: dict, scenario, files: list, tables: dict | None) -> Outputs:
    m = scenario.target.feature_size
    est = js.get("estimation") or {}
    if (est.get("intrinsics") or {}).get("refined"):  # the plan and servo believed this K
        scenario = replace(scenario, camera=replace(scenario.camera,
                                                    K_estimated=np.array(est["K"], float)))
    views = est.get("views") or {}
    est_initial, est_desired = _pose(views.get("initial")), _pose(views.get("desired"))
    goal = js.get("desired_features") or {}
    s_star = np.array(goal["s"], float) if goal.get("s") is not None else None
    plan_w = plan_R = plan_t = None
    joints = {name: _load_joints(out / file, tables) for name, file in JOINT_FILES.items()
              if file in files and scenario.robot is not None}
    if "plan.csv" in files:
        path = out / "plan.csv"
        header, rows = _read_csv(path, tables)
        P = _columns(path, header, rows, ["w", "tx", "ty", "tz"]
                     + [f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)])
        plan_w = P[:, 0]
        plan_t, plan_R = P[:, 1:4], P[:, 4:].reshape(-1, 3, 3)
        _check_poses(path, plan_R, plan_t)
        if scenario.robot is not None and "q1" in header:  # a joint plan's own q1..qn
            joints["plan"] = _load_joints(path, tables)[:2]
    runs = {}
    for name, file in (("tracking", "tracking.csv"), ("baseline", "baseline.csv")):
        if file in files:
            runs[name] = _load_run(out / file, name, m, js.get(name) or {}, tables)
    return Outputs(out, js, scenario, est_initial, est_desired, s_star, plan_w, plan_R, plan_t,
                   runs.get("tracking"), runs.get("baseline"), joints)


# --- drawing helpers -----------------------------------------------------------------------------

def _new_figure(name: str, layout: str | None = "constrained"):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGURES[name], dpi=DPI, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _length_unit(o: Outputs, unit: str) -> str:
    return o.units if unit == "length" else unit


def _kind_unit(o: Outputs, kind: str) -> str:
    from .joint_path import JOINT_UNITS

    return {"depth": o.units, "fov": "px", "occlusion": "deg", "occlusion_eq19": "1",
            "collision": o.units, "visibility": o.units, **JOINT_UNITS}.get(kind, "")


def _sphere_outline_px(K, c, r, n: int = 120) -> np.ndarray | None:
    """(n, 2) pixel outline of the image of a camera-frame sphere (exact ellipse), or None."""
    if not c[2] > r:
        return None
    center, N = pixel_ellipse_from_normalized(K, sphere_ellipse(c, r))
    return ellipse_boundary(center, N, n)


def _track_pixels(o: Outputs, S: np.ndarray) -> np.ndarray:
    """(k, n_entities, 2) pixel positions of a sequence of feature vectors S (k, m)."""
    K = o.scenario.camera.K_estimated
    out = []
    for x in o.scenario.target.feature_slices():
        out.append(pixel_from_normalized(K, S[:, x.start:x.start + 2]))
    return np.stack(out, axis=1)


def _setup_image_axes(ax, o: Outputs, pad: float = 0.0) -> None:
    """Image rectangle 0..width x 0..height (px), v down, equal aspect, border drawn."""
    from matplotlib.patches import Rectangle

    cam = o.scenario.camera
    W, H = cam.width, cam.height
    ax.add_patch(Rectangle((0, 0), W, H, fill=False, edgecolor="black", linewidth=1.5, zorder=1))
    m = o.scenario.planner.margins.image_px
    if m > 0:
        ax.add_patch(Rectangle((m, m), W - 2 * m, H - 2 * m, fill=False, edgecolor=VIOLATION,
                               linewidth=0.8, linestyle=":", zorder=1))
    ax.set_xlim(-pad * W, (1 + pad) * W)
    ax.set_ylim((1 + pad) * H, -pad * H)  # v down, as in images
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.xaxis.set_ticks_position("top")
    ax.xaxis.set_label_position("top")


def _draw_image(ax, o: Outputs, pose: Pose | PoseView, K, *, fill: float = 0.35, lw: float = 1.5,
                style: str = "-", labels: bool = True, zorder: float = 3) -> None:
    """The exact image of the target seen from a world pose with intrinsics K."""
    from matplotlib.colors import to_rgba
    from matplotlib.patches import Polygon

    tgt = o.scenario.target
    C = camera_from_parent(pose, tgt.centers)
    near = _depth_order(C)
    for i, (lab, e, c) in enumerate(zip(tgt.labels, tgt.entities, C)):
        col = entity_color(i)
        zorder = zorder + 0.01 * near[i]  # nearer entities in front, as in the image
        if e.radius > 0:
            P = _sphere_outline_px(K, c, e.radius)
            if P is None:
                continue
            ax.add_patch(Polygon(P, closed=True, facecolor=to_rgba(col, fill), edgecolor=col,
                                 linewidth=lw, linestyle=style, zorder=zorder))
            top = P[np.argmin(P[:, 1])]
            anchor = (P[:, 0].mean(), top[1])
        else:
            if not c[2] > 0:
                continue
            uv = pixel_from_normalized(K, c[:2] / c[2])
            ax.plot(*uv, marker="o", color=col, markersize=6, zorder=zorder + 0.1,
                    markerfacecolor=col if fill > 0 else "none")  # fill 0: an outline image
            anchor = (uv[0], uv[1] - 6)
        if labels:
            ax.annotate(lab, anchor, xytext=(0, 4), textcoords="offset points", ha="center",
                        va="bottom", fontsize=9, color=col, zorder=zorder + 1)


def _depth_order(C: np.ndarray) -> np.ndarray:
    """(n,) rank of each camera-frame centre from the farthest (0) to the nearest."""
    return np.argsort(np.argsort(-np.linalg.norm(C, axis=1)))


def _entity_legend_handles(o: Outputs):
    from matplotlib.lines import Line2D

    tgt = o.scenario.target
    return [Line2D([], [], color=entity_color(i), marker="o" if e.radius == 0 else "s",
                   linestyle="none", markersize=8, label=lab)
            for i, (lab, e) in enumerate(zip(tgt.labels, tgt.entities))]


def save_figure(fig, path, fmt: str = "png") -> Path:
    """Save a figure atomically (a temporary file in the same directory, then os.replace)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, format=fmt, dpi=DPI)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


# --- 3-D scene -----------------------------------------------------------------------------------

def frustum_corners(o: Outputs, size: float) -> np.ndarray:
    """(4, 3) the image corners' rays in the camera frame (true K), the longest `size` long."""
    cam = o.scenario.camera
    corners = np.array([[0, 0], [cam.width, 0], [cam.width, cam.height], [0, cam.height]], float)
    xy = normalized_from_pixel(cam.K, corners)
    P = np.hstack([xy, np.ones((4, 1))])
    return P * (size / np.max(np.linalg.norm(P, axis=1)))


def _frustum_segments(o: Outputs, pose: Pose | PoseView, size: float) -> list[np.ndarray]:
    """Line segments (world) of a camera frustum of depth `size` at a pose (true K)."""
    Wp = frustum_corners(o, size) @ pose.R.T + pose.t
    segs = [np.array([pose.t, q]) for q in Wp]
    segs += [np.array([Wp[k], Wp[(k + 1) % 4]]) for k in range(4)]
    return segs


def _box_faces(ob) -> list[np.ndarray]:
    V = box_vertices(ob.center, ob.size, ob.R)  # index = 4 sx + 2 sy + sz over {0, 1}
    quads = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    return [V[list(q)] for q in quads]


def _sphere_mesh(center, radius, n: int = 18):
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 2 * n), np.linspace(0, np.pi, n))
    return (center[0] + radius * np.cos(u) * np.sin(v), center[1] + radius * np.sin(u) * np.sin(v),
            center[2] + radius * np.cos(v))


def _violation_steps(o: Outputs, run: Run) -> list[tuple[dict, int]]:
    """(violation, step index of its worst margin) for each violation of a run."""
    out = []
    for v in run.violations:
        k = int(np.argmin(np.abs(run.t - float(v.get("worst_time_s", 0.0)))))
        out.append((v, k))
    return out


def world_layout(sc) -> tuple[tuple[int, int, int], bool]:
    """(world axes drawn as the 3-D axes' x, y, vertical; vertical points down?). The vertical
    is the robot base's z axis (an arm stands on its base: z up in a robot's world), else -y
    (y points down in the paper's frames, z, the optical axis of F*, runs into the picture);
    the horizontal pair is ordered so that the drawing is not mirrored."""
    if sc.robot is not None:
        up = np.asarray(sc.robot.base.R, float)[:, 2]
        u = int(np.argmax(np.abs(up)))
        sign = 1.0 if up[u] > 0 else -1.0
    else:
        u, sign = 1, -1.0
    a, b = (k for k in range(3) if k != u)
    if sign * np.linalg.det(np.eye(3)[[a, b, u]]) < 0:
        a, b = b, a
    return (a, b, u), sign < 0


def _d(P, order) -> np.ndarray:
    """World (x, y, z) -> the 3-D axes' coordinates, in world_layout's order."""
    P = np.asarray(P, dtype=float)
    return P[..., list(order)]


def ortho_views(sc) -> tuple:
    """(title, (horizontal, vertical) world axes, vertical pointing down, rect) of the top,
    front and side views of figure_scene, in world_layout's axes."""
    (a, b, u), down = world_layout(sc)
    out = []
    for name, (i, j), flip, rect in (("top", (a, b), False, (0.53, 0.52, 0.21, 0.40)),
                                     ("front", (a, u), down, (0.775, 0.52, 0.21, 0.40)),
                                     ("side", (b, u), down, (0.53, 0.07, 0.21, 0.38))):
        # looking along up x right (the screen's up and right in world axes)
        look = np.cross(np.eye(3)[j] * (-1 if flip else 1), np.eye(3)[i])
        k = int(np.argmax(np.abs(look)))
        along = f"{'+' if look[k] > 0 else '-'}{'xyz'[k]}"
        out.append((f"{name} (looking along {along}{', down' if name == 'top' else ''})",
                    (i, j), flip, rect))
    return tuple(out)


def figure_scene(o: Outputs, runs=("plan", "tracking", "baseline"), *, title: str | None = None,
                 frustums_along: str | None = "tracking", view: tuple | None = None):
    """3-D world scene: target, obstacles, camera frustums, camera paths (equal axis scales)."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    sc = o.scenario
    order, down = world_layout(sc)

    def d(P):
        return _d(P, order)

    fig = _new_figure("scene", layout=None)  # constrained layout cuts 3-D axis labels
    ax = fig.add_axes((0.02, 0.0, 0.47, 0.95), projection="3d")
    pts = [sc.initial.t, sc.desired.t]
    handles = []
    tgt = sc.target
    for i, (lab, e) in enumerate(zip(tgt.labels, tgt.entities)):
        col = entity_color(i)
        if e.radius > 0:
            X, Y, Z = d(np.stack(_sphere_mesh(e.center, e.radius), axis=-1)).transpose(2, 0, 1)
            ax.plot_surface(X, Y, Z, color=col, alpha=0.5, linewidth=0.2, edgecolor=col,
                            shade=True)
            pts += [e.center + e.radius, e.center - e.radius]
        else:
            ax.scatter(*d(e.center), color=col, s=36, depthshade=False)
            pts.append(e.center)
        handles.append(Line2D([], [], color=col, marker="o", linestyle="none", markersize=8,
                              label=lab))
    for k, ob in enumerate(sc.obstacles):
        if ob.kind == "box":
            faces = _box_faces(ob)
            ax.add_collection3d(Poly3DCollection([d(f) for f in faces], facecolor=OBSTACLE,
                                                 alpha=0.18, edgecolor="0.3", linewidth=0.8))
            pts += list(np.vstack(faces))
        else:
            X, Y, Z = d(np.stack(_sphere_mesh(ob.center, ob.radius), axis=-1)).transpose(2, 0, 1)
            ax.plot_surface(X, Y, Z, color=OBSTACLE, alpha=0.18, linewidth=0.3, edgecolor="0.4")
            pts += [ob.center + ob.radius, ob.center - ob.radius]
    if sc.obstacles:
        handles.append(Patch(facecolor=OBSTACLE, alpha=0.3, edgecolor="0.3", label="obstacle"))

    paths = {}
    if "plan" in runs and o.plan_world is not None:
        paths["plan"] = o.plan_world[1]
    for name in ("tracking", "baseline"):
        run = getattr(o, name)
        if name in runs and run is not None and len(run.t):
            paths[name] = run.tvec
    for name, P in paths.items():
        label, kw = PATH_STYLES[name]
        ax.plot(*d(P).T, **kw)
        handles.append(Line2D([], [], label=label, **kw))
        pts += list(P)
    arms = arm_poses(o)
    for j, (_, A) in enumerate(arms):
        ax.plot(*d(A).T, **_arm_style(j, len(arms)))
        pts += list(A)
    if arms:
        handles.append(Line2D([], [], label=arm_label(o, arms),
                              **_arm_style(len(arms) - 1, len(arms))))
    P = np.array(pts)
    span = float(np.max(P.max(axis=0) - P.min(axis=0)))
    size = 0.07 * span
    segs, ends, marks = [], [], []
    if frustums_along and frustums_along in paths:
        R, t = (o.plan_world if frustums_along == "plan" else
                (getattr(o, frustums_along).R, getattr(o, frustums_along).tvec))
        # evenly spaced along the path's length, not its time (the camera slows down at the end)
        P = paths[frustums_along]
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
        for a in np.linspace(0.0, arc[-1], 8)[1:-1]:
            k = int(np.searchsorted(arc, a))
            segs += _frustum_segments(o, PoseView(R[k], t[k]), 0.7 * size)
        ax.add_collection3d(Line3DCollection([d(s_) for s_ in segs], colors="0.5",
                                             linewidths=0.8))
    for pose, name in ((sc.initial, "F°"), (sc.desired, "F*")):
        fr = _frustum_segments(o, pose, size)
        ax.add_collection3d(Line3DCollection([d(s_) for s_ in fr], colors="black",
                                             linewidths=1.4))
        tip = pose.t - 1.1 * size * pose.R[:, 1]  # above the camera (its y is down)
        ax.text(*d(tip), name, fontsize=12, fontweight="bold", ha="center", va="bottom")
        pts += list(np.vstack(fr))
        ends += fr
    handles.append(Line2D([], [], color="black", marker=">", markerfacecolor="none",
                          linestyle="none", markersize=9, label="camera frustum at F°, F*"))
    if segs:
        handles.append(Line2D([], [], color="0.5", marker=">", markerfacecolor="none",
                              linestyle="none", markersize=7,
                              label="camera along the "
                              + {"plan": "planned", "tracking": "executed",
                                 "baseline": "baseline"}[frustums_along] + " path"))
    # violations of the runs drawn: a red cross at the camera centre where each is worst
    marked = False
    for name in ("tracking", "baseline"):
        run = getattr(o, name)
        if name in runs and run is not None and len(run.t):
            for j, (v, k) in enumerate(_violation_steps(o, run)):
                ax.scatter(*d(run.tvec[k]), marker="x", color=VIOLATION, s=70, linewidths=2,
                           depthshade=False, zorder=10)
                marks.append(run.tvec[k])
                marked = True
    if marked:
        handles.append(Line2D([], [], color=VIOLATION, marker="x", linestyle="none",
                              markersize=8, markeredgewidth=2,
                              label="violation (camera where worst)"))
    P = d(np.array(pts, float).reshape(-1, 3))
    lo, hi = P.min(axis=0), P.max(axis=0)
    pad = 0.04 * (hi - lo).max()
    lo, hi = lo - pad, hi + pad
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(*((hi[2], lo[2]) if down else (lo[2], hi[2])))
    ax.set_box_aspect(tuple(hi - lo), zoom=1.05)  # equal scales on the three axes
    u = o.units
    ax.set_xlabel(f"{'xyz'[order[0]]} ({u})")
    ax.set_ylabel(f"{'xyz'[order[1]]} ({u})")
    ax.set_zlabel(f"{'xyz'[order[2]]} ({u}{', down' if down else ''})")
    elev, azim = view if view is not None else (25, -120)
    ax.view_init(elev=elev, azim=azim)
    fig.suptitle(title or f"{sc.name}: scene and camera paths (world frame, {u})", y=0.97)
    _orthographic_views(fig, o, paths, segs, ends, marks, np.array(pts, float).reshape(-1, 3),
                        arms)
    fig.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.775, 0.04), fontsize=9,
               frameon=False)
    return fig


def _orthographic_views(fig, o: Outputs, paths: dict, along: list, ends: list, marks: list,
                        pts: np.ndarray, arms: list = ()) -> None:
    """Top, front and side views of the scene (orthographic, equal scales): does a path pass
    above, beside or through an obstacle? A sphere's projection is a circle of its radius."""
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.patches import Circle

    sc = o.scenario
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.04 * float(np.max(hi - lo))
    for title, (i, j), down, rect in ortho_views(sc):
        ax = fig.add_axes(rect)
        for k, e in enumerate(sc.target.entities):
            if e.radius > 0:
                ax.add_patch(Circle((e.center[i], e.center[j]), e.radius, alpha=0.5, zorder=3,
                                    facecolor=entity_color(k), edgecolor=entity_color(k)))
            else:
                ax.plot(e.center[i], e.center[j], "o", color=entity_color(k), markersize=4,
                        zorder=3)
        for ob in sc.obstacles:
            if ob.kind == "box":
                ax.add_collection(PolyCollection([f[:, [i, j]] for f in _box_faces(ob)],
                                                 facecolor=OBSTACLE, alpha=0.08, edgecolor="0.3",
                                                 linewidth=0.6, zorder=2))
            else:
                ax.add_patch(Circle((ob.center[i], ob.center[j]), ob.radius, alpha=0.25,
                                    facecolor=OBSTACLE, edgecolor="0.3", zorder=2))
        for name, P in paths.items():
            ax.plot(P[:, i], P[:, j], zorder=4, **PATH_STYLES[name][1])
        for k, (_, A) in enumerate(arms):
            ax.plot(A[:, i], A[:, j], zorder=3, **dict(_arm_style(k, len(arms)), linewidth=1.6,
                                                      markersize=2))
        for segs, col, lw in ((along, "0.5", 0.6), (ends, "black", 1.0)):
            ax.add_collection(LineCollection([s_[:, [i, j]] for s_ in segs], colors=col,
                                             linewidths=lw, zorder=4))
        if marks:
            M = np.array(marks)
            ax.plot(M[:, i], M[:, j], "x", color=VIOLATION, markersize=8, markeredgewidth=2,
                    linestyle="none", zorder=6)
        ax.set_xlim(lo[i] - pad, hi[i] + pad)
        ax.set_ylim(*((hi[j] + pad, lo[j] - pad) if down else (lo[j] - pad, hi[j] + pad)))
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(f"{'xyz'[i]} ({o.units})", fontsize=8)
        ax.set_ylabel(f"{'xyz'[j]} ({o.units}{', down' if down else ''})", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_title(title, fontsize=9)
        ax.grid(True, linewidth=0.3, alpha=0.5)


# --- the arm ---------------------------------------------------------------------------------------

ARM = "#5a4632"  # dark brown: not an entity colour, not red, not the paths' black/grey
ARM_POSES = 4


def _arm_style(j: int, count: int) -> dict:
    """Line style of the j-th of `count` arm poses: later poses more opaque."""
    return {"color": ARM, "linewidth": 2.6, "marker": "o", "markersize": 3.5,
            "alpha": 0.3 + 0.7 * (j + 1) / max(count, 1)}


def arm_points(spec, q) -> np.ndarray:
    """(k, 3) world points of the arm of a RobotSpec at joints q (rad): the root, the origin of
    each link on the chain to the flange (robot.origins, the URDF's FK), the camera centre."""
    from .arm import camera_pose, kinematics

    robot = kinematics(spec)
    P = np.array(robot.origins(np.asarray(q, float))).T * spec.scale @ spec.base.R.T + spec.base.t
    return np.vstack([P, camera_pose(spec, robot, q).t])


def arm_poses(o: Outputs, count: int = ARM_POSES) -> list[tuple[str, np.ndarray]]:
    """(label, arm_points) at `count` instants evenly spaced over the executed run (the plan's
    joints along w without one); [] without a robot or joints."""
    if o.scenario.robot is None:
        return []
    if "tracking" in o.joints:
        t, Q = o.joints["tracking"][:2]
        names = [f"{x:.3g}" for x in t]
    elif "plan" in o.joints:
        t, Q = o.joints["plan"]
        names = [f"{x:.2g}" for x in t]
    else:
        return []
    ok = np.flatnonzero(np.all(np.isfinite(Q), axis=1))
    if not ok.size:
        return []
    ks = sorted({int(ok[int(round(a))]) for a in np.linspace(0, ok.size - 1, count)})
    return [(names[k], arm_points(o.scenario.robot, Q[k])) for k in ks]


def arm_label(o: Outputs, arms: list) -> str:
    """'arm (ur5) at t = 0, 0.42, 1.3 s' (executed) or '... at w = 0, 0.5, 1' (planned)."""
    at = ", ".join(lab for lab, _ in arms)
    where = f"t = {at} s" if "tracking" in o.joints else f"w = {at}"
    return f"arm ({Path(o.scenario.robot.model).stem}) at {where}"


def joint_range(q: np.ndarray, lo: float, hi: float, margin: float) -> tuple[float, float]:
    """y-range of a joint panel: the motion q (finite, rad), and each limit (URDF and less
    margin) that lies within max(0.5 rad, the motion's span) of it; ±2pi would flatten it."""
    d_lo, d_hi = float(np.min(q)), float(np.max(q))
    reach = max(d_hi - d_lo, 0.5)
    y_lo = min([d_lo, *(v for v in (lo, lo + margin) if v > d_lo - reach)])
    y_hi = max([d_hi, *(v for v in (hi, hi - margin) if v < d_hi + reach)])
    pad = 0.06 * max(y_hi - y_lo, 0.1)
    return y_lo - pad, y_hi + pad


def _plan_time(w: np.ndarray, lambda2: float) -> np.ndarray:
    """The servo's time of path parameter w: t = -ln(1 - w) / lambda2 (inf at w = 1)."""
    with np.errstate(divide="ignore"):
        return -np.log1p(-np.asarray(w, float)) / lambda2


def joint_curves(o: Outputs) -> tuple[list, float, dict]:
    """([(run, t, q (k, n))], t_end, the plan verdict's first violation or {}) of the joints
    figure and panel: the plan at the servo's timing up to t_end, execution, baseline. t_end:
    the runs' end, or where the plan fails (+25 %) if later; the verdict is the joint plan's
    when it is the plan drawn."""
    lam2 = o.scenario.control.lambda2
    robot_js = o.result.get("robot") or {}
    verdict = ((robot_js.get("joint_plan") if robot_js.get("plan_used") == "joints"
                else robot_js) or {}).get("first_violation") or {}
    ends = [o.joints[r][0][-1] for r in ("tracking", "baseline") if r in o.joints]
    if verdict.get("w_first") is not None and verdict["w_first"] < 0.99:
        ends.append(1.25 * float(_plan_time(verdict["w_first"], lam2)))
    t_end = max(ends) if ends else float(_plan_time(0.99, lam2))
    curves = []
    if "plan" in o.joints:
        w, Q = o.joints["plan"]
        t = _plan_time(w, lam2)
        curves.append(("plan", t[t <= t_end], Q[t <= t_end]))
    curves += [(r, o.joints[r][0], o.joints[r][1]) for r in ("tracking", "baseline")
               if r in o.joints]
    return curves, t_end, verdict


def figure_joints(o: Outputs, *, title: str | None = None):
    """Joint positions over t against their limits: plan (at the servo's timing w(t)),
    execution and baseline; URDF limits solid red, less joint_margin dashed, stops as x."""
    from matplotlib.lines import Line2D

    from .arm import kinematics

    spec = o.scenario.robot
    robot = kinematics(spec)
    n = robot.n
    ncol = 2
    nrow = (n + 1) // ncol + (1 if n % ncol == 0 else 0)  # a free panel for the legend
    fig = _new_figure("joints")
    axes = fig.subplots(nrow, ncol, squeeze=False, sharex=True)
    lam2 = o.scenario.control.lambda2
    curves, t_end, verdict = joint_curves(o)
    follow = " (the arm following the free-camera plan)" if o.result.get("plan_joints") else ""
    labels = {"plan": "planned" + follow, "tracking": "executed",
              "baseline": "plain IBVS (baseline)"}
    stops = [(r, (o.result.get(r) or {}).get("arm") or {}) for r in ("tracking", "baseline")]
    for i in range(n):
        ax = axes.flat[i]
        lo, hi = robot.lower[i], robot.upper[i]
        data = [c[2][:, i] for c in curves]
        finite = np.concatenate([d[np.isfinite(d)] for d in data]) if data else np.zeros(0)
        for run, t, Q in curves:
            ax.plot(t, Q[:, i], **PATH_STYLES[run][1])
        if finite.size:
            ax.set_ylim(*joint_range(finite, lo, hi, spec.joint_margin))
        for v, style in ((lo, "-"), (hi, "-"), (lo + spec.joint_margin, "--"),
                         (hi - spec.joint_margin, "--")):
            if np.isfinite(v):
                ax.axhline(v, color=VIOLATION, linestyle=style, linewidth=1.0 if style == "-"
                           else 0.8)
        for run, a in stops:
            st = a.get("stop") or {}
            if st.get("index") == i:
                ax.plot(st["time_s"], st["q"], "x", color=VIOLATION, markersize=10,
                        markeredgewidth=2.2, zorder=6)
                ax.annotate(f"{'execution' if run == 'tracking' else 'baseline'} stops",
                            (st["time_s"], st["q"]), xytext=(6, -12), textcoords="offset points",
                            color=VIOLATION, fontsize=8)
        if verdict.get("joint") == robot.joints[i] and "plan" in o.joints:
            w, Q = o.joints["plan"]
            k = int(np.argmin(np.abs(w - verdict["w_first"])))
            if np.isfinite(Q[k, i]) and _plan_time(w[k], lam2) <= t_end:
                ax.plot(_plan_time(w[k], lam2), Q[k, i], "o", markerfacecolor="none",
                        color=VIOLATION, markersize=9, markeredgewidth=1.6, zorder=6)
        ax.set_title(f"q{i + 1} ({robot.joints[i]}), limits [{lo:.4g}, {hi:.4g}] rad",
                     fontsize=9, loc="left")
        ax.set_ylabel("rad")
        ax.grid(True, linewidth=0.3, alpha=0.6)
        ax.set_xlim(0.0, t_end)
    for i in range(n):  # the lowest panel of each column carries the time axis
        if i + ncol >= n:
            axes.flat[i].set_xlabel("time t (s)")
            axes.flat[i].tick_params(labelbottom=True)
    handles = [Line2D([], [], label=labels[r], **PATH_STYLES[r][1]) for r, _, _ in curves]
    handles += [Line2D([], [], color=VIOLATION, linewidth=1.0, label="URDF limit"),
                Line2D([], [], color=VIOLATION, linestyle="--", linewidth=0.8,
                       label=f"limit less joint_margin ({spec.joint_margin:g} rad)"),
                Line2D([], [], color=VIOLATION, marker="x", linestyle="none", markersize=9,
                       markeredgewidth=2, label="protective stop (a command past a limit)")]
    if verdict.get("joint"):
        handles.append(Line2D([], [], color=VIOLATION, marker="o", markerfacecolor="none",
                              linestyle="none", markersize=8,
                              label="plan: " + verdict.get("constraint", "") + " from here"))
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    list(axes.flat)[n].legend(handles=handles, loc="center", fontsize=9, frameon=False)
    fig.suptitle(title or f"{o.scenario.name}: {robot.name} joint positions against their "
                 f"limits (plan at the servo's timing w = 1 - exp(-{lam2:g} t))")
    return fig


# --- camera views --------------------------------------------------------------------------------

def figure_view(o: Outputs, which: str = "initial", *, title: str | None = None):
    """The true image at F° ('initial') or F* ('desired'): true K, true pose, no noise."""
    sc = o.scenario
    pose = sc.initial if which == "initial" else sc.desired
    name = "F°" if which == "initial" else "F*"
    fig = _new_figure(f"view_{which}")
    ax = fig.add_subplot()
    _setup_image_axes(ax, o)
    _draw_image(ax, o, pose, sc.camera.K)
    ax.set_title(title or f"{sc.name}: camera view at {name} (true pose and K, no noise)", pad=10)
    _image_legend(fig, o, extra=[])
    return fig


def _image_legend(fig, o: Outputs, extra: list) -> None:
    from matplotlib.lines import Line2D

    handles = _entity_legend_handles(o) + extra
    m = o.scenario.planner.margins.image_px
    if m > 0:
        handles.append(Line2D([], [], color=VIOLATION, linestyle=":", linewidth=0.8,
                              label=f"{m:g} px inside the border (required margin)"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 3),
               fontsize=9, frameon=False)


# --- image trajectories --------------------------------------------------------------------------

def _draw_track(ax, uv: np.ndarray, color: str, style: str, lw: float = 1.4, ends: bool = True,
                alpha: float = 1.0) -> None:
    """One entity's image trajectory (k, 2) px; start o, end ◇ (the paper's markers)."""
    ok = np.all(np.isfinite(uv), axis=1)
    uv = uv[ok]
    if len(uv) == 0:
        return
    ax.plot(uv[:, 0], uv[:, 1], color=color, linestyle=style, linewidth=lw, alpha=alpha, zorder=4)
    if ends:
        ax.plot(*uv[0], marker="o", markersize=7, markerfacecolor="white", markeredgecolor=color,
                markeredgewidth=1.8, zorder=6)
        ax.plot(*uv[-1], marker="D", markersize=6.5, markerfacecolor=color,
                markeredgecolor="black", markeredgewidth=0.8, zorder=6)


def _run_end_poses(run: Run) -> tuple[PoseView, PoseView]:
    return PoseView(run.R[0], run.tvec[0]), PoseView(run.R[-1], run.tvec[-1])


def figure_image_trajectories(o: Outputs, show=("plan", "tracking"), *, title: str | None = None):
    """Planned (model, dashed) and/or executed (measured, solid) image trajectories."""
    from matplotlib.lines import Line2D

    sc = o.scenario
    fig = _new_figure("image_trajectories")
    ax = fig.add_subplot()
    _setup_image_axes(ax, o)
    extra = []
    drawn = []
    if "tracking" in show and o.tracking is not None:
        # the true images at the start and at the end of the execution, faint
        first, last = _run_end_poses(o.tracking)
        _draw_image(ax, o, first, sc.camera.K, fill=0.12, lw=0.8, labels=False, zorder=2)
        _draw_image(ax, o, last, sc.camera.K, fill=0.12, lw=0.8, labels=False, zorder=2)
    elif "plan" in show and o.plan_world is not None:
        R, t = o.plan_world
        for k in (0, -1):
            _draw_image(ax, o, PoseView(R[k], t[k]), sc.camera.K_estimated, fill=0.12, lw=0.8,
                        labels=False, zorder=2)
    if "plan" in show and o.plan_features is not None:
        UV = _track_pixels(o, o.plan_features)
        both = "tracking" in show and o.tracking is not None  # then the executed ends only
        for i in range(UV.shape[1]):
            _draw_track(ax, UV[:, i], entity_color(i), "--", lw=1.6, ends=not both)
        extra.append(Line2D([], [], color="black", linestyle="--", label="planned (model)"))
        drawn.append("planned")
    if "tracking" in show and o.tracking is not None:
        UV = _track_pixels(o, o.tracking.s_meas)
        for i in range(UV.shape[1]):
            _draw_track(ax, UV[:, i], entity_color(i), "-", lw=1.0)
        extra.append(Line2D([], [], color="black", linestyle="-", label="executed (measured)"))
        drawn.append("executed")
        _mark_violations(ax, o, o.tracking)
    extra += _end_marker_handles()
    what = " and ".join(drawn) if drawn else "no"
    ax.set_title(title or f"{sc.name}: {what} image trajectories", pad=10)
    _image_legend(fig, o, extra)
    return fig


def _end_marker_handles():
    from matplotlib.lines import Line2D

    return [Line2D([], [], marker="o", markerfacecolor="white", markeredgecolor="black",
                   linestyle="none", label="start"),
            Line2D([], [], marker="D", markerfacecolor="0.4", markeredgecolor="black",
                   linestyle="none", label="end")]


def _mark_violations(ax, o: Outputs, run: Run) -> int:
    """Red crosses on the image where each violation of a run is worst, with a note each;
    red dots on the entity trajectories at every step where that constraint is violated."""
    from matplotlib.patches import Polygon

    tgt = o.scenario.target
    labels = tgt.labels
    UV = _track_pixels(o, run.s_meas)
    margins = o.run_margins.get(run.name)
    notes = []
    for j, (v, k) in enumerate(_violation_steps(o, run)):
        ents = [labels.index(e) for e in v.get("entities", []) if e in labels]
        if margins is not None and v["constraint"] in margins[0]:
            row = margins[3][margins[0].index(v["constraint"])]
            bad = np.flatnonzero(row < 0)
            for i in ents:
                ax.plot(UV[bad, i, 0], UV[bad, i, 1], linestyle="none", marker=".",
                        color=VIOLATION, markersize=4, zorder=7)
        # the true images at the worst step, in red outline, for the entities involved
        C = camera_from_parent(PoseView(run.R[k], run.tvec[k]), tgt.centers)
        for i in ents:
            e = tgt.entities[i]
            if e.radius > 0:
                P = _sphere_outline_px(o.scenario.camera.K, C[i], e.radius)
                if P is not None:
                    ax.add_patch(Polygon(P, closed=True, fill=False, edgecolor=VIOLATION,
                                         linewidth=1.0, zorder=7))
        where = [UV[k, i] for i in ents if np.all(np.isfinite(UV[k, i]))]
        unit = _length_unit(o, v.get("unit", ""))
        text = (f"{j + 1}: {v['constraint']}: {v['worst_margin']:.3g} {unit} at "
                f"t = {v['worst_time_s']:.2f} s")
        labelled: list = []
        for p in where:
            ax.plot(*p, marker="x", color=VIOLATION, markersize=11, markeredgewidth=2.2, zorder=8)
            if any(np.hypot(*(p - q)) < 25 for q in labelled):
                continue  # the entities overlap there: one number is enough
            labelled.append(p)
            ax.annotate(str(j + 1), p, xytext=(6, 6), textcoords="offset points",
                        color=VIOLATION, fontsize=9, fontweight="bold", zorder=9,
                        bbox={"boxstyle": "circle,pad=0.15", "facecolor": "white",
                              "edgecolor": VIOLATION, "linewidth": 0.8, "alpha": 0.9})
        notes.append(text)
    lost = run.summary.get("lost")
    if lost:
        notes.append(f"features lost at t = {lost['time_s']:.2f} s: {lost['reason']}")
    if notes:
        shown = notes[:6] + ([f"... and {len(notes) - 6} more"] if len(notes) > 6 else [])
        x, y, ha, va = _emptiest_corner(o, UV.reshape(-1, 2))
        ax.text(x, y, "\n".join(shown), transform=ax.transAxes, fontsize=8,
                color=VIOLATION, va=va, ha=ha, zorder=10,
                bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": VIOLATION})
    return len(notes)


def _emptiest_corner(o: Outputs, uv: np.ndarray) -> tuple[float, float, str, str]:
    """(x, y, ha, va) in axes fraction of the image quadrant holding the fewest points uv."""
    cam = o.scenario.camera
    uv = uv[np.all(np.isfinite(uv), axis=1)]
    best = None
    for right in (False, True):
        for low in (True, False):
            inu = uv[:, 0] > cam.width / 2 if right else uv[:, 0] <= cam.width / 2
            inv = uv[:, 1] > cam.height / 2 if low else uv[:, 1] <= cam.height / 2
            n = int(np.sum(inu & inv))
            if best is None or n < best[0]:
                best = (n, right, low)
    _, right, low = best
    return (0.99 if right else 0.01, 0.01 if low else 0.99, "right" if right else "left",
            "bottom" if low else "top")


def figure_image_baseline(o: Outputs, *, title: str | None = None):
    """Plain-IBVS image trajectories (measured) with the baseline's violations marked."""
    from matplotlib.lines import Line2D

    sc = o.scenario
    fig = _new_figure("image_baseline")
    ax = fig.add_subplot()
    _setup_image_axes(ax, o)
    run = o.baseline
    first, last = _run_end_poses(run)
    _draw_image(ax, o, first, sc.camera.K, fill=0.12, lw=0.8, labels=False, zorder=2)
    _draw_image(ax, o, last, sc.camera.K, fill=0.12, lw=0.8, labels=False, zorder=2)
    UV = _track_pixels(o, run.s_meas)
    for i in range(UV.shape[1]):
        _draw_track(ax, UV[:, i], entity_color(i), "-", lw=1.2)
        ok = np.all(np.isfinite(UV[:, i]), axis=1)
        ax.plot(UV[ok, i, 0], UV[ok, i, 1], linestyle="none", marker=".", markersize=2.5,
                color=entity_color(i), zorder=4)
    n = _mark_violations(ax, o, run)
    extra = [Line2D([], [], color="black", label=f"plain IBVS (measured, every {_dt(run):g} s)",
                    marker=".", markersize=3)]
    extra += _end_marker_handles()
    if n:
        extra.append(Line2D([], [], color=VIOLATION, marker="x", linestyle="none",
                            markeredgewidth=2, label="violation (worst; red: where violated)"))
    nv = len(run.violations)
    ax.set_title(title or f"{sc.name}: plain IBVS image trajectories, "
                 f"{nv} violation{'s' if nv != 1 else ''}", pad=10)
    _image_legend(fig, o, extra)
    return fig


def _dt(run: Run) -> float:
    return float(np.round(run.t[1] - run.t[0], 6)) if len(run.t) > 1 else 0.0


# --- margins -------------------------------------------------------------------------------------

def _group_style(o: Outputs, group: str) -> dict:
    """Line style of a group of margin rows: entity colours, two-coloured dashes for pairs."""
    labels = o.scenario.target.labels
    parts = [p for p in group.split("/") if p != "camera"]
    cols = [entity_color(labels.index(p)) if p in labels else OBSTACLE for p in parts]
    if len(cols) >= 2:
        return {"color": cols[0], "gapcolor": cols[1], "linestyle": (0, (4, 3)), "linewidth": 1.6}
    return {"color": cols[0] if cols else "black", "linestyle": "-", "linewidth": 1.4}


def _plot_margin_kinds(axes_by_kind: dict, o: Outputs, x: np.ndarray, names, kinds, required,
                       M: np.ndarray) -> dict:
    """One subplot per kind: one curve per entity / pair / obstacle group (min over its rows).

    Returns kind -> (lowest value, highest value, [minimum of each group], required)."""
    from .servo import row_group

    stats = {}
    for kind, ax in axes_by_kind.items():
        rows = [i for i, k in enumerate(kinds) if k == kind]
        if not rows:
            ax.text(0.5, 0.5, "no such constraint", transform=ax.transAxes, ha="center",
                    va="center", color="0.5")
            continue
        groups: dict = {}
        for i in rows:
            groups.setdefault(row_group(names[i]), []).append(i)
        lo, hi, mins = np.inf, -np.inf, []
        for g, idx in groups.items():
            y = np.min(M[idx], axis=0)
            y = np.where(np.isfinite(y), y, np.nan)
            low = float(np.nanmin(y)) if np.any(np.isfinite(y)) else np.nan
            ax.plot(x, y, label=f"{g} (min {low:.3g})", **_group_style(o, g))
            if np.isfinite(low):
                lo, hi = min(lo, low), max(hi, float(np.nanmax(y)))
                mins.append(low)
        req = float(np.max(required[rows]))
        ax.axhline(0.0, color="black", linewidth=0.9, zorder=1)
        if req > 0:
            ax.axhline(req, color=VIOLATION, linewidth=1.0, linestyle="--", zorder=1)
        stats[kind] = (lo, hi, mins, req)
    return stats


def _zoom_limits(lo: float, hi: float, mins: list, req: float) -> tuple[float, float, bool]:
    """(bottom, top, cut): y-limits showing 0, the required margin and the lowest dips.

    Values far above the required margin say only "not binding", so the axis is cut at
    max(6 required, 2.5 x the tightest group's minimum, 3 |deepest violation|) when the
    required margin is > 0; each curve's minimum is in the legend.
    """
    if not np.isfinite(lo):
        return -1.0, 1.0, False
    top, cut = hi, False
    if req > 0:
        cap = max(6.0 * req, 2.5 * max(min(mins), 0.0), 3.0 * max(-lo, 0.0))
        if hi > cap:
            top, cut = cap, True
    bottom = min(0.0, lo)
    span = max(top - bottom, 1e-9)
    return bottom - 0.08 * span, top + 0.08 * span, cut


def _apply_zoom(axes: list, stat: tuple | None) -> bool:
    if stat is None:
        return False
    b, t, cut = _zoom_limits(*stat)
    for ax in axes:
        ax.set_ylim(b, t)
    return cut


def _kinds_present(*kind_lists) -> list[str]:
    present = {k for ks in kind_lists for k in ks}
    return [k for k in KIND_ORDER if k in present] + sorted(present - set(KIND_ORDER))


def _required_text(o: Outputs, kind: str) -> str:
    key = _MARGIN_KEYS.get(kind)
    if key is None:
        return ""
    return f"required {getattr(o.scenario.planner.margins, key):g} {_kind_unit(o, kind)}"


def _margin_title(o: Outputs, kind: str, cut: bool, with_required: bool = True) -> str:
    t = KIND_TITLES.get(kind, kind)
    if with_required and _required_text(o, kind):
        t += f": {_required_text(o, kind)}"
    return t + ("  (axis cut above: far from binding)" if cut else "")


def figure_margins_plan(o: Outputs, *, title: str | None = None):
    """Planned margins along w by kind (planning model: K_estimated, estimated poses)."""
    names, kinds, required, M = o.plan_margins
    present = _kinds_present(kinds)
    fig = _new_figure("margins_plan")
    axes = fig.subplots(len(present), 1, sharex=True, squeeze=False)[:, 0]
    by_kind = dict(zip(present, axes))
    stats = _plot_margin_kinds(by_kind, o, o.plan_w, names, kinds, required, M)
    for kind, ax in by_kind.items():
        cut = _apply_zoom([ax], stats.get(kind))
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
        ax.set_ylabel(f"{kind} ({_kind_unit(o, kind)})")
        ax.set_title(_margin_title(o, kind, cut), fontsize=9, loc="left")
        ax.grid(True, linewidth=0.3, alpha=0.6)
    axes[-1].set_xlabel("path parameter w (1)")
    axes[-1].set_xlim(0, 1)
    fig.suptitle(title or f"{o.scenario.name}: planned margins along w (planning model; "
                 "black: limit 0, red dashed: required)")
    return fig


def _shade_phases(ax, run: Run) -> None:
    reg = [k for k, p in enumerate(run.phase) if p == "regulate"]
    if reg:
        ax.axvspan(run.t[reg[0]], run.t[reg[-1]], color="0.92", zorder=0, linewidth=0)


def figure_margins_execution(o: Outputs, *, title: str | None = None):
    """Margins along t by kind against the true scene: execution (left) and baseline (right)."""
    runs = [r for r in (o.tracking, o.baseline) if r is not None and r.name in o.run_margins]
    present = _kinds_present(*(o.run_margins[r.name][1] for r in runs))
    fig = _new_figure("margins_execution")
    axes = fig.subplots(len(present), len(runs), squeeze=False)
    for c, run in enumerate(runs):
        names, kinds, required, M = o.run_margins[run.name]
        by_kind = dict(zip(present, axes[:, c]))
        stats = _plot_margin_kinds(by_kind, o, run.t, names, kinds, required, M)
        short = list(run.summary.get("shortfalls") or [])
        for kind, ax in by_kind.items():
            _shade_phases(ax, run)
            for v, k in _violation_steps(o, run):
                if v.get("kind") == kind:
                    ax.plot(run.t[k], v["worst_margin"], marker="x", color=VIOLATION,
                            markersize=9, markeredgewidth=2, zorder=8)
            for v in short:
                if v.get("kind") == kind:
                    ax.plot(v["worst_time_s"], v["worst_margin"], marker="o", color=VIOLATION,
                            markerfacecolor="none", markersize=9, markeredgewidth=1.5, zorder=8)
            # each subplot its own scale: a shortfall of 0.3 deg must not vanish next to a
            # baseline violation of -16 deg
            cut = _apply_zoom([ax], stats.get(kind))
            ax.set_title(_margin_title(o, kind, cut, with_required=c == 0), fontsize=9,
                         loc="left")
            ax.set_xlim(run.t[0], run.t[-1])
            ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=7, frameon=False)
            ax.grid(True, linewidth=0.3, alpha=0.6)
            if c == 0:
                ax.set_ylabel(f"{kind} ({_kind_unit(o, kind)})")
        axes[0, c].annotate(_run_title(run), (0.5, 1.0), xycoords="axes fraction",
                            xytext=(0, 18), textcoords="offset points", ha="center",
                            fontsize=11, fontweight="bold")
        axes[-1, c].set_xlabel("time t (s)")
    fig.suptitle(title or f"{o.scenario.name}: margins along t against the true scene\n"
                 "black: limit 0, red dashed: required margin; red x: violation (< 0), "
                 "red o: shortfall (below required); grey band: regulation", fontsize=11)
    return fig


def _run_title(run: Run) -> str:
    nv = len(run.violations)
    base = "execution (tracking the plan)" if run.name == "tracking" else "plain IBVS (baseline)"
    return f"{base}: {nv} violation{'s' if nv != 1 else ''}"


# --- feature errors and velocities ---------------------------------------------------------------

def _pixel_errors(o: Outputs, run: Run) -> np.ndarray:
    """(n, n_entities) max |W (s_meas - s_ref)| (px) over each entity's feature components."""
    tgt = o.scenario.target
    K = o.scenario.camera.K_estimated
    out = np.full((len(run.t), len(tgt.entities)), np.nan)
    for k in range(len(run.t)):
        if not np.all(np.isfinite(run.s_meas[k])):
            continue
        W = pixel_error_matrix(tgt, K, run.s_ref[k])
        e = np.abs(W @ (run.s_meas[k] - run.s_ref[k]))
        out[k] = [np.max(e[sl]) for sl in tgt.feature_slices()]
    return out


def _running_mean(y: np.ndarray, n: int) -> np.ndarray:
    """Centred running mean over n samples (nan-aware; shorter windows at the ends)."""
    ok = np.isfinite(y)
    k = np.ones(n)
    num = np.convolve(np.where(ok, y, 0.0), k, mode="same")
    den = np.convolve(ok.astype(float), k, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def _smoothing_window(run: Run) -> int:
    """Samples of the running mean drawn over noisy signals: 0.5 s, at most 1/40 of the run."""
    dt = _dt(run)
    if dt <= 0:
        return 1
    return int(round(min(0.5, (run.t[-1] - run.t[0]) / 40.0) / dt))


def _plot_noisy(ax, t, y, n: int, **kw) -> None:
    """Every sample thin and faint, and (n >= 3) the running mean over n samples on top."""
    if n >= 3:
        ax.plot(t, y, linewidth=0.5, alpha=0.35, **{k: v for k, v in kw.items() if k != "label"})
        ax.plot(t, _running_mean(y, n), linewidth=1.4, **kw)
    else:
        ax.plot(t, y, linewidth=1.0, **kw)


def figure_errors_velocities(o: Outputs, *, title: str | None = None):
    """Feature errors (px, log) and the commanded camera twist over time, per run."""
    runs = [r for r in (o.tracking, o.baseline) if r is not None and len(r.t)]
    fig = _new_figure("errors_velocities")
    axes = fig.subplots(3, len(runs), squeeze=False)
    u = o.units
    comp = (("x", "black"), ("y", "0.45"), ("z", "0.72"))
    labels = o.scenario.target.labels
    for c, run in enumerate(runs):
        n = _smoothing_window(run)
        E = _pixel_errors(o, run)
        ax = axes[0, c]
        for i in range(E.shape[1]):
            _plot_noisy(ax, run.t, np.maximum(E[:, i], 1e-3), n, color=entity_color(i),
                        label=labels[i])
        ax.set_yscale("log")
        ref = "s_p(w) while tracking, s* after" if run.name == "tracking" else "s*"
        ax.set_title(f"feature error max |s - s_ref| per entity (reference: {ref})", fontsize=9,
                     loc="left")
        ax.set_ylabel("error (px)")
        for r, (name, scale, unit) in enumerate(((("v", 1.0, f"{u}/s")),
                                                 ("ω", 180 / math.pi, "deg/s")), start=1):
            ax = axes[r, c]
            for j, (axis, col) in enumerate(comp):
                _plot_noisy(ax, run.t, scale * run.twist[:, 3 * (r - 1) + j], n, color=col,
                            label=f"{name}{axis}")
            ax.axhline(0, color="black", linewidth=0.5)
            what = "translational" if r == 1 else "angular"
            ax.set_title(f"commanded {what} camera velocity (camera frame)", fontsize=9,
                         loc="left")
            ax.set_ylabel(f"{name} ({unit})")
        for ax in axes[:, c]:
            _shade_phases(ax, run)
            ax.set_xlim(run.t[0], run.t[-1])
            ax.grid(True, linewidth=0.3, alpha=0.6)
        axes[-1, c].set_xlabel("time t (s)")
        head = _run_title(run).split(":")[0]
        if n >= 3:
            head += f"; thick: {n * _dt(run):.2g} s running mean"
        axes[0, c].annotate(head, (0.5, 1.0), xycoords="axes fraction", xytext=(0, 18),
                            textcoords="offset points", ha="center", fontsize=11,
                            fontweight="bold")
    for r in range(3):
        axes[r, -1].legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8,
                           frameon=False)
    fig.suptitle(title or f"{o.scenario.name}: feature errors and camera velocities "
                 "(grey band: final regulation)")
    return fig


# --- animation -----------------------------------------------------------------------------------

def _animation_frames(run: Run, UV: np.ndarray) -> np.ndarray:
    """Step indices of the frames: evenly spaced in time and in image motion half and half
    (plain IBVS does everything in its first few tenths of a second), the first and last
    steps and every violation's worst step included."""
    n = len(run.t)
    step = np.nan_to_num(np.nanmax(np.linalg.norm(np.diff(UV, axis=0), axis=2), axis=1)
                         if n > 1 else np.zeros(0))
    motion = np.concatenate([[0.0], np.cumsum(step)])
    clock = np.arange(n, dtype=float)
    mix = 0.5 * clock / max(clock[-1], 1.0) + 0.5 * motion / max(motion[-1], 1e-12)
    want = np.linspace(0.0, mix[-1], max(2, min(n, ANIMATION_FRAMES)))
    picks = set(np.searchsorted(mix, want).clip(0, n - 1).tolist()) | {0, n - 1}
    for v in run.violations:
        picks.add(int(np.argmin(np.abs(run.t - float(v.get("worst_time_s", 0.0))))))
    return np.array(sorted(picks), dtype=int)


def write_animation(o: Outputs, path: Path, run_name: str = "tracking") -> list[Path]:
    """The true camera view over a run as GIF (PillowWriter), plus MP4 when ffmpeg exists.

    At most ANIMATION_FRAMES frames, evenly spaced over the run (the last one included); the
    artists are made once and moved, so a frame costs one draw.
    """
    from matplotlib import animation
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    run = getattr(o, run_name)
    sc = o.scenario
    tgt = sc.target
    UV = _track_pixels(o, run.s_meas)
    frames = _animation_frames(run, UV)
    fig = Figure(figsize=(8.0, 6.6), dpi=ANIMATION_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    _setup_image_axes(ax, o)
    _draw_image(ax, o, sc.desired, sc.camera.K, fill=0.0, lw=0.8, style=":", labels=False,
                zorder=2)
    trails = [ax.plot([], [], color=entity_color(i), linewidth=1.0, alpha=0.8, zorder=4)[0]
              for i in range(len(tgt.entities))]
    blobs = []
    for i, e in enumerate(tgt.entities):
        if e.radius > 0:
            # nearly opaque and painted far to near, so that occlusion looks like occlusion
            blobs.append(ax.fill([0], [0], color=entity_color(i), alpha=0.85, zorder=3)[0])
        else:
            blobs.append(ax.plot([], [], marker="o", color=entity_color(i), markersize=6,
                                 linestyle="none", zorder=3)[0])
    what = "execution" if run_name == "tracking" else "plain IBVS"
    head = ax.set_title("", fontsize=10)
    fig.legend(handles=_entity_legend_handles(o), loc="outside lower center",
               ncol=min(len(tgt.entities), 6), fontsize=9, frameon=False)

    def draw(k: int) -> None:
        C = camera_from_parent(PoseView(run.R[k], run.tvec[k]), tgt.centers)
        near = _depth_order(C)
        for i, e in enumerate(tgt.entities):
            blobs[i].set_zorder(3 + 0.01 * near[i])
            uv = UV[:k + 1, i]
            trails[i].set_data(uv[:, 0], uv[:, 1])
            if e.radius > 0:
                P = _sphere_outline_px(sc.camera.K, C[i], e.radius)
                blobs[i].set_xy(P if P is not None else np.zeros((1, 2)))
                blobs[i].set_visible(P is not None)
            elif C[i, 2] > 0:
                blobs[i].set_data(*([v] for v in pixel_from_normalized(sc.camera.K,
                                                                       C[i, :2] / C[i, 2])))
        head.set_text(f"{sc.name}: {what}, true camera view at t = {run.t[k]:5.2f} s "
                      f"({run.phase[k]}); dotted: the view at F*")

    draw(int(frames[-1]))
    fig.canvas.draw()
    fig.set_layout_engine("none")  # freeze the layout: it would be redone for every frame
    written = []
    writers = [("gif", animation.PillowWriter(fps=ANIMATION_FPS))]
    if animation.writers.is_available("ffmpeg"):
        writers.append(("mp4", animation.FFMpegWriter(fps=ANIMATION_FPS)))
    for ext, writer in writers:
        target = path.with_suffix(f".{ext}")
        tmp = target.with_name(f".{target.stem}.tmp.{ext}")
        try:
            with writer.saving(fig, str(tmp), ANIMATION_DPI):
                for k in frames:
                    draw(int(k))
                    writer.grab_frame()
            os.replace(tmp, target)
        finally:
            if tmp.exists():
                tmp.unlink()
        written.append(target)
    return written


# --- all figures ---------------------------------------------------------------------------------

def figure_detections(o: Outputs, which: str):
    """The image at F° ('initial') or F* ('desired') with the fitted ellipses, centres, labels."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Ellipse
    from PIL import Image

    d = o.result["detections"][which]
    with Image.open(d["image"]) as im:
        img = np.asarray(im.convert("RGB"))
    h, w = img.shape[:2]
    fig = Figure(figsize=(8.0, 8.0 * h / w + 0.4), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.imshow(img, extent=(0, w, h, 0), interpolation="nearest")
    for i, e in enumerate(d["entities"]):
        u, v = e["center_px"]
        col = "red" if e["cut"] else "white"
        if e["kind"] == "sphere":
            a, b = e["axes_px"]
            ax.add_patch(Ellipse((u, v), 2 * a, 2 * b, angle=np.degrees(e["angle_rad"]),
                                 fill=False, color=col, lw=1.0, ls="--" if e["cut"] else "-"))
            ax.plot(u, v, "+", color=col, ms=8, mew=1.2)
            dv = -b - 6
        else:
            ax.plot(u, v, "x", color=col, ms=7, mew=1.2)
            dv = -10
        ax.annotate(e["label"] + (" (cut)" if e["cut"] else ""), (u, v + dv), color=col,
                    ha="center", va="bottom", fontsize=8,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "black", "alpha": 0.45, "lw": 0})
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(f"detections in {Path(d['image']).name} ({'F°' if which == 'initial' else 'F*'}, "
                 f"matched by {d['matching']})" + (f"\nAMBIGUOUS: {d['ambiguity']}"
                                                    if d["ambiguity"] else ""), fontsize=9)
    return fig


def figure_names(o: Outputs) -> list[str]:
    """The figures the saved outputs allow (a failed job has fewer)."""
    names = ["scene", "view_initial", "view_desired"] if o.scenario.has_truth else []
    names += [n for n in DETECTIONS if (o.result.get("detections") or {}).get(n.split("_")[1])]
    if o.plan_features is not None or o.tracking is not None:
        names.append("image_trajectories")
    if o.baseline is not None and len(o.baseline.t):
        names.append("image_baseline")
    if o.plan_R is not None and o.est_initial is not None and o.est_desired is not None:
        names.append("margins_plan")
    if any(r is not None and len(r.t) for r in (o.tracking, o.baseline)):
        names += ["margins_execution", "errors_velocities"]
    if o.joints:
        names.append("joints")
    return names


def make_figure(o: Outputs, name: str):
    """The matplotlib Figure `name` (one of FIGURES) of the outputs."""
    makers = {
        "scene": figure_scene,
        "view_initial": lambda o: figure_view(o, "initial"),
        "view_desired": lambda o: figure_view(o, "desired"),
        "image_trajectories": figure_image_trajectories,
        "image_baseline": figure_image_baseline,
        "margins_plan": figure_margins_plan,
        "margins_execution": figure_margins_execution,
        "errors_velocities": figure_errors_velocities,
        "joints": figure_joints,
    }
    if name in DETECTIONS:
        return figure_detections(o, name.split("_")[1])
    if name not in makers:
        raise ValueError(f"unknown figure {name!r}; expected one of {', '.join(makers)}")
    return makers[name](o)


def is_figure_file(name: str) -> bool:
    """True for a file name vsplan writes in OUT/figures/ (any format); others are the user's."""
    stem, _, ext = name.rpartition(".")
    return stem in (*FIGURES, *ANIMATIONS, *DETECTIONS) and ext in (*FORMATS, "gif", "mp4")


def remove_figures(fig_dir) -> None:
    """Delete the figure and animation files vsplan writes (any format) from fig_dir."""
    d = Path(fig_dir)
    if d.is_dir():
        for p in d.iterdir():
            if p.is_file() and is_figure_file(p.name):
                p.unlink()


def install_figures(new_dir, fig_dir) -> None:
    """Put the figures drawn in new_dir in place of fig_dir's whole (results.replace_dir);
    files in fig_dir that vsplan did not write are carried over."""
    new_dir, fig_dir = Path(new_dir), Path(fig_dir)
    if fig_dir.is_dir():
        for p in fig_dir.iterdir():
            if not is_figure_file(p.name) and not (new_dir / p.name).exists():
                os.replace(p, new_dir / p.name)
    replace_dir(new_dir, fig_dir)


def write_figures(out_dir, fmt: str = "png", animate: bool = False,
                  outputs: Outputs | None = None) -> list[Path]:
    """Draw every figure the outputs in OUT allow into OUT/figures/<name>.<fmt>.

    fmt: png | pdf | svg. animate: also the camera view over time (animation.gif, and
    animation_baseline.gif). Returns the written paths; OutputsError if OUT is unusable.
    """
    if fmt not in FORMATS:
        raise ValueError(f"figure format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    o = outputs if outputs is not None else load_outputs(out_dir)
    fig_dir = Path(out_dir) / "figures"
    # Drawn in a temporary directory that then replaces OUT/figures/ whole: an interrupted or
    # failed run leaves the earlier figures as they were, never a partial set.
    tmp = Path(tempfile.mkdtemp(prefix=".figures-", suffix=".tmp", dir=out_dir))
    register_scratch(tmp)
    os.chmod(tmp, 0o755)  # mkdtemp makes it 0700; OUT/figures/ is an ordinary directory
    try:
        written = []
        for name in figure_names(o):
            fig = make_figure(o, name)
            written.append(save_figure(fig, tmp / f"{name}.{fmt}", fmt))
        if animate:
            for stem, run in zip(ANIMATIONS, ("tracking", "baseline")):
                if getattr(o, run) is not None and len(getattr(o, run).t):
                    written += write_animation(o, tmp / stem, run)
        install_figures(tmp, fig_dir)
    finally:
        release_scratch(tmp)
    return [fig_dir / p.name for p in written]
