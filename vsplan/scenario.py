"""Scenario: the frozen description of one planning problem, its YAML format and validation.

All geometry is in the scenario's world frame and length unit; angles in radians (docs/design.md §3,
§4). The format is described once, by ``SCENARIO_SPEC`` (built with vsplan.spec from the
dataclasses below, whose ``param`` fields carry each default, bound and meaning); the same
description validates files, yields the JSON Schema (``json_schema()``), the reference table
(``reference_markdown()``, docs/scenario.md) and the starter file (``starter_yaml()``).

Validation happens before any work and stops at the first problem with one line naming the
field: ``target.spheres[1].radius: must be > 0, got -2 (line 12)``. Beyond the structure it
checks the geometry at both end poses with the planner's own margin function
(``vsplan.planner.pose_margins``, so each margin exists once), so a scenario that validates can
be planned for (though the planner may still find it infeasible).
"""

from __future__ import annotations

import errno
import os
import re
import select
import stat
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from . import __version__
from . import constraints as cons, limits as L
from .camera import Camera, check_intrinsics
from .geometry import (
    Pose, check_rotation, matrix_from_rotvec, rotvec_from_matrix,
)
from .spec import (
    Array, Choice, Color, Ctx, Either, Field, FieldError, ListOf, Number, Object, String, check,
    commented_yaml,
    data_from_dataclass, dataclass_from_data, json_schema as _json_schema, load_yaml,
    markdown_table, object_from_dataclass, param, reference_rows,
)
from .target import Point, Sphere, Target, check_target_rank


class ScenarioError(FieldError):
    """An invalid scenario: one line 'field.path: problem (line n)'; a ValueError.

    Attributes: path, problem, line (or None) and source (the file, or '').
    """

    def __init__(self, path: str, problem: str, line: int | None = None, source: str = "",
                 column: int | None = None):
        self.source = source
        super().__init__(path, problem, line, column)


# --- the scenario (frozen dataclasses; the defaults below are the format's defaults) ----------

@dataclass(frozen=True)
class Noise:
    """Image noise: Gaussian with std_px, clipped to +-clip_px (pixels)."""

    std_px: float = param(0.0, "standard deviation of the Gaussian pixel noise (px)", minimum=0,
                          maximum=L.MAX_PX)
    clip_px: float = param(1.0, "noise is clipped to +-clip_px (px)", exclusive_minimum=0,
                           maximum=L.MAX_PX)


@dataclass(frozen=True)
class CameraSpec:
    """True intrinsics K (simulation only), believed K_estimated, image size, noise."""

    K: np.ndarray
    K_estimated: np.ndarray
    width: int
    height: int
    noise: Noise = Noise()

    @property
    def true(self) -> Camera:
        return Camera(self.K, self.width, self.height)

    @property
    def believed(self) -> Camera:
        return Camera(self.K_estimated, self.width, self.height)


@dataclass(frozen=True)
class BoxObstacle:
    """Box with centre (3,), full side lengths size (3,) and orientation R (box axes in world)."""

    center: np.ndarray
    size: np.ndarray
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    kind = "box"


@dataclass(frozen=True)
class SphereObstacle:
    """Ball obstacle: centre (3,) and radius, world frame."""

    center: np.ndarray
    radius: float
    kind = "sphere"


@dataclass(frozen=True)
class Margins:
    """Safety margins: image border (px), occlusion (deg), clearance, depth, visibility (length).

    visibility: distance kept between every obstacle and every line of sight / viewing cone.
    """

    image_px: float = param(5.0, "every entity's image stays this far inside the image border (px)",
                            minimum=0, maximum=L.MAX_PX)
    occlusion_deg: float = param(0.5, "angular gap kept between the viewing cones of any two "
                                 "entities (deg)", minimum=0, maximum=180)
    clearance: float = param(2.0, "distance kept from the camera centre to every obstacle and "
                             "target-sphere surface (length)", minimum=0, maximum=L.MAX_LENGTH)
    depth: float = param(0.0, "every entity's nearest point stays this far in front of the "
                         "camera (length)", minimum=0, maximum=L.MAX_LENGTH)
    visibility: float = param(0.5, "distance kept between every obstacle and every line of sight "
                              "/ viewing cone (length)", minimum=0,
                              maximum=L.MAX_LENGTH)


@dataclass(frozen=True)
class PlannerConfig:
    """Path planner: path degrees, collocation, margins, objective and solver options."""

    degree_rotation: int = param(4, "polynomial degree in w of the Cayley vector q(w) "
                                 "(1 = straight line)", minimum=1, maximum=L.MAX_DEGREE,
                                 key=("degree", "rotation"))
    degree_translation: int = param(4, "polynomial degree in w of the translation t(w) "
                                    "(1 = straight line)", minimum=1, maximum=L.MAX_DEGREE,
                                    key=("degree", "translation"))
    collocation: int = param(50, "number of collocation points in (0, 1)", minimum=1,
                            maximum=L.MAX_COLLOCATION)
    margins: Margins = param(Margins(), "safety margins")
    objective: str = param("length", "length: minimise the path length; none: feasibility only",
                           choices=("length", "none"))
    solver: str = param("ipopt", "NLP solver (CasADi)", choices=("ipopt", "sqpmethod"))
    point_occlusion: str = param("cone", "point/sphere occlusion test: cone (exact, docs/math.md §3 "
                                 "g_p), paper (eq 19, not a visibility test), off",
                                 choices=("cone", "paper", "off"))
    visibility: bool = param(True, "obstacles must not hide the target (issue #10)")
    transcription: str = param("adaptive", "adaptive: margins held where they bind, added "
                               "round by round from the dense check (exchange method; uniform "
                               "is its fallback); uniform: every margin at every collocation "
                               "point (docs/performance.md: which is faster where)",
                               choices=("adaptive", "uniform"))
    end_margins: str = param("ramp", "ramp: near an end pose whose margin is below the required "
                             "one, require only the end's own margin, ramping to the full "
                             "requirement over 0.1 of w (hard limits hold everywhere); strict: "
                             "an end pose below a required margin is infeasible",
                             choices=("ramp", "strict"))
    starts: int = param(8, "number of starts of the multi-start route search (with obstacles "
                       "and the adaptive transcription, the screening stops once 3 starts "
                       "reach its best coarse optimum)", minimum=1, maximum=L.MAX_STARTS)
    dense_samples: int = param(2001, "samples of the dense feasibility check along w (at least 4 per "
                              "collocation interval)", minimum=L.MIN_DENSE_SAMPLES,
                              maximum=L.MAX_DENSE_SAMPLES)
    max_refinements: int = param(3, "collocation refinements when the dense check fails",
                                 minimum=0, maximum=L.MAX_REFINEMENTS)
    max_iter: int = param(500, "solver iteration limit per start", minimum=1,
                          maximum=L.MAX_ITERATIONS)
    iteration_budget: int = param(5000, "solver iterations the whole plan may spend, summed "
                                  "over every solve (screening, exchange rounds, phase 1, "
                                  "refinement): where it ends decides the verdict, the same "
                                  "on any machine", minimum=1, maximum=L.MAX_ITERATIONS)
    max_cpu_time: float = param(30.0, "safety net: wall-time limit of the whole plan, build "
                                 "and refinement included (s; IPOPT solves stop at it); a plan "
                                 "that fails after reaching it has status timeout",
                                 exclusive_minimum=0, maximum=L.MAX_TIME_S)


@dataclass(frozen=True)
class EstimationConfig:
    """Virtual visual servoing pose estimation (paper §3.1)."""

    method: str = param("se3", "se3: exact SE(3) update; rotvec: paper eq 10-13 with the "
                        "corrected M (docs/math.md §5)", choices=("se3", "rotvec"))
    measurement: str = param("analytic", "analytic: features from the closed forms; rendered: "
                             "moments of rendered images", choices=("analytic", "rendered"))
    gain: float = param(1.0, "step gain", exclusive_minimum=0, maximum=10)
    damping: float = param(1e-3, "Levenberg-Marquardt damping mu", minimum=0, maximum=1e12)
    max_iter: int = param(200, "iteration limit", minimum=1, maximum=L.MAX_ITERATIONS)
    tol_px: float = param(1e-6, "stop when the largest feature residual is below this (px)",
                          exclusive_minimum=0, maximum=L.MAX_PX)
    intrinsics: str = param("refine", "refine: estimate fx, fy, cx, cy jointly with both poses, "
                            "falling back to fixed when the target and views do not determine "
                            "them; fixed: trust K_estimated (docs/estimation.md)",
                            choices=("fixed", "refine"))
    intrinsics_prior_pct: float = param(5.0, "refine: std of the prior on fx, fy, cx, cy around "
                                        "K_estimated (% of each)", exclusive_minimum=0,
                                        maximum=1e3)


@dataclass(frozen=True)
class ControlConfig:
    """Closed-loop IBVS tracking of the planned features (paper eq 28)."""

    # Defaults measured on the paper's scenes (issue #6): the tracking error under calibration
    # error scales with lambda2/lambda1; the final pose jitter under noise with lambda1 dt.
    lambda1: float = param(5.0, "feedback gain (1/s); lambda1 dt < 2", exclusive_minimum=0)
    lambda2: float = param(0.25, "path-parameter rate: w = 1 - exp(-lambda2 t) (1/s)",
                           exclusive_minimum=0, maximum=1e6)
    dt: float = param(0.02, "control period (s)", exclusive_minimum=0)
    duration: float = param(20.0, "tracking phase (s)", exclusive_minimum=0,
                            maximum=L.MAX_TIME_S)
    regulation_time: float = param(10.0, "final regulation to s* (s)", exclusive_minimum=0,
                                   maximum=L.MAX_TIME_S)
    regulation_gain: float = param(1.0, "feedback gain of the final regulation (1/s); below "
                                   "lambda1 so that image noise shakes the settled camera less; "
                                   "regulation_gain dt < 2", exclusive_minimum=0)
    tol_px: float = param(0.15, "settling floor of noise-free images (px); with noise each "
                          "feature's floor comes from camera.noise, desired_frames and the "
                          "loop gain (docs/design.md, Settling)", exclusive_minimum=0,
                          maximum=L.MAX_PX)
    desired_frames: int = param(100, "s* is the mean of at least this many images taken at F* "
                                "(the goal of IBVS is no more accurate than its image)", minimum=1,
                                maximum=L.MAX_FRAMES)
    goal_accuracy_pct: float = param(0.1, "more images are averaged into s* until it fixes F* "
                                     "to this 1-sigma accuracy (% of the distance travelled)",
                                     exclusive_minimum=0)
    goal_accuracy_deg: float = param(0.1, "... and its rotation to this 1-sigma accuracy (deg)",
                                     exclusive_minimum=0)
    max_desired_frames: int = param(2000, "at most this many images are averaged into s*",
                                    minimum=1, maximum=L.MAX_FRAMES)
    feedforward: bool = param(True, "add the planned feature velocity ds_p/dt")
    interaction: str = param("current", "interaction matrix: current (measured features, planned "
                             "depth) or planned", choices=("current", "planned"))


#: scenario length units a robot accepts, in units per metre (URDFs are in metres)
ROBOT_UNITS = {"m": 1.0, "cm": 100.0, "mm": 1000.0}


@dataclass(frozen=True)
class RobotSpec:
    """The arm carrying the camera (docs/design.md §17): URDF model, frames (scenario lengths),
    initial joints (rad), margin kept from the position limits (rad), velocity-limit fraction."""

    model: str  # ur5 | panda | a URDF path (resolved against the scenario file)
    base: Pose  # robot root frame in the world
    hand_eye: Pose  # camera in the flange frame
    q_initial: tuple
    joint_margin: float = 0.05
    speed_scale: float = 1.0
    tool: str | None = None  # flange link (default: the model's, or the deepest leaf)
    scale: float = 1000.0  # scenario length units per metre (from `units`)
    planning: str = "joints"  # joints: joint polynomials in the NLP; camera: free camera only
    joint_degree: int = 4  # degree of the joint polynomials q(w)
    min_manipulability: float = 0.01  # floor on sqrt(det(J J^T)) along a joint plan (m-based)
    q_desired: tuple | None = None  # joints at F* found by validation's reach check (rad; derived)


@dataclass(frozen=True)
class Scenario:
    """One planning problem: camera, true poses F° and F*, target, obstacles, settings.

    With images (paths of the pictures taken at F° and F*), the poses may be None (unknown):
    the measured features then come from the images (vsplan.detect).
    """

    name: str
    camera: CameraSpec
    initial: Pose | None  # true camera pose F° in the world (None: unknown, images given)
    desired: Pose | None  # true camera pose F* in the world
    target: Target
    obstacles: tuple = ()
    description: str = ""
    units: str = "mm"
    seed: int = 0
    planner: PlannerConfig = PlannerConfig()
    estimation: EstimationConfig = EstimationConfig()
    control: ControlConfig = ControlConfig()
    source: str = ""  # the file it was loaded from ('' when built in code)
    images: tuple[str, str] | None = None  # (initial, desired) image files
    robot: RobotSpec | None = None  # the arm carrying the camera (eye-in-hand)

    @property
    def has_truth(self) -> bool:
        """Whether the true poses are known (simulation), not only the images."""
        return self.initial is not None and self.desired is not None

    def summary(self) -> str:
        """'3 spheres, 0 points, 1 obstacle'."""
        return ", ".join(
            _count(n, word) for n, word in ((len(self.target.spheres), "sphere"),
                                            (len(self.target.points), "point"),
                                            (len(self.obstacles), "obstacle"))
        )

    @property
    def obstacle_labels(self) -> list[str]:
        """Obstacle names used in messages: obstacles[k] (box|sphere)."""
        return [f"obstacles[{k}] ({ob.kind})" for k, ob in enumerate(self.obstacles)]


def _count(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


# --- the format (one description; validator, JSON Schema, docs and starter file use it) ------

_LENGTH = Number(minimum=-L.MAX_LENGTH, maximum=L.MAX_LENGTH)
_VEC3 = Array((3,), _LENGTH)  # a position (length)
_ROTVEC3 = Array((3,), Number(minimum=-L.MAX_ROTVEC, maximum=L.MAX_ROTVEC))
_MATRIX = Array((3, 3), Number(minimum=-2, maximum=2))  # a rotation matrix
_K = Array((3, 3), Number(minimum=-L.MAX_INTRINSIC, maximum=L.MAX_INTRINSIC))
_SIZE = Number(exclusive_minimum=0, minimum=L.MIN_LENGTH, maximum=L.MAX_LENGTH)
_ROTVEC = "orientation as a rotation vector (rad): R = exp([rotvec]x)"
_R = "orientation as a 3x3 rotation matrix (rows), orthonormal to 1e-6 with det +1"


def _default(name: str):
    return Scenario.__dataclass_fields__[name].default


_POSE = Object(
    {
        "rotvec": Field(_ROTVEC3, _ROTVEC + "; R maps camera axes to world axes",
                        default_note="give rotvec or R"),
        "R": Field(_MATRIX, _R + "; columns are the camera axes in the world",
                   default_note="give rotvec or R"),
        "t": Field(_VEC3, "camera centre in the world frame (length)", required=True),
    },
    "a camera pose: give exactly one of rotvec or R, and t",
    one_of=(("rotvec", "R"),),
)


def _frame(doc: str) -> Object:
    return Object(
        {"rotvec": Field(_VEC3, _ROTVEC, default_note="give rotvec or R"),
         "R": Field(_MATRIX, _R, default_note="give rotvec or R"),
         "t": Field(_VEC3, "origin (length)", required=True)},
        doc, one_of=(("rotvec", "R"),),
    )


_ROBOT = Object(
    {
        "model": Field(String(nonempty=True, one_line=True), "`ur5`, `panda` (shipped "
                       "kinematic URDFs) or a URDF file (relative to the scenario file)",
                       required=True),
        "tool": Field(String(nonempty=True, one_line=True), "flange link of the URDF",
                      default_note="tool0 (ur5), panda_link8 (panda), else the deepest leaf"),
        "base": Field(_frame("robot root frame in the world (length)"),
                      "pose of the robot's root link in the world (length)", required=True),
        "hand_eye": Field(_frame("camera in the flange frame (length)"),
                          "camera pose in the flange frame (length)", required=True),
        "q_initial": Field(ListOf(Number()), "joint angles at F° (rad), one per actuated joint "
                           "from the root to the flange; poses.initial = base·FK(q)·hand_eye",
                           required=True),
        "joint_margin": Field(Number(minimum=0), "distance kept from every joint position "
                              "limit (rad)", default=0.05),
        "speed_scale": Field(Number(exclusive_minimum=0, maximum=1), "fraction of the URDF "
                             "velocity limits the motion may use", default=1.0),
        "planning": Field(String(choices=("joints", "camera")), "`joints`: plan joint polynomials with "
                          "joint limits, speeds and manipulability in the NLP (the camera "
                          "pose by FK); `camera`: the free-camera plan, with the arm's verdict",
                          default="joints"),
        "joint_degree": Field(Number(integer=True, minimum=1, maximum=12), "degree of the joint "
                              "polynomials q(w) (planning: joints)", default=4),
        "min_manipulability": Field(Number(minimum=0), "floor on the manipulability "
                                    "sqrt(det(J J^T)) along a joint plan (metre-based)",
                                    default=0.01),
    },
    "the arm carrying the camera; the URDF is in metres and `units` must be m, cm or mm "
    "(lengths are converted)",
)
_SPHERE = Object(
    {
        "center": Field(_VEC3, "centre in the world frame (length)", required=True),
        "radius": Field(_SIZE, "radius (length)", required=True),
    },
    "a sphere",
)
_COLOR = "colour in the images (detection, `vsplan render`)"
_TARGET_SPHERE = Object(
    {**_SPHERE.fields, "color": Field(Color(), _COLOR, default_note="none: matched by the fit")},
    "a target sphere",
)
_POINT = Object(
    {
        "position": Field(_VEC3, "position in the world frame (length)", required=True),
        "color": Field(Color(), _COLOR + " of its marker", default_note="none: matched by the fit"),
        "size_px": Field(Number(exclusive_minimum=0, maximum=1000), "marker diameter (px)",
                         default_note="8"),
    },
    "a target point with its image marker",
)
_BOX = Object(
    {
        "center": Field(_VEC3, "centre in the world frame (length)", required=True),
        "size": Field(Array((3,), _SIZE),
                      "full side lengths along the box axes (length)", required=True),
        "rotvec": Field(_ROTVEC3, _ROTVEC + " of the box axes", default_note="axis-aligned"),
        "R": Field(_MATRIX, _R + "; columns are the box axes in the world",
                   default_note="axis-aligned"),
    },
    "a solid box, optionally rotated (at most one of rotvec or R)",
    at_most_one=(("rotvec", "R"),),
)

SCENARIO_SPEC = Object(
    {
        "name": Field(String(nonempty=True, one_line=True), "scenario name used in reports",
                      default_note="the file name without extension"),
        "description": Field(String(), "what the scene is and why it exists",
                             default=_default("description")),
        "units": Field(String(nonempty=True, one_line=True), "length unit of every length in "
                       "the file (a label; with a robot m, cm or mm)",
                       default=_default("units")),
        "seed": Field(Number(integer=True, minimum=0, maximum=2**63 - 1),
                      "seed of the image-noise generator",
                      default=_default("seed")),
        "camera": Field(
            Object(
                {
                    "image_size": Field(Array((2,), Number(integer=True, exclusive_minimum=0,
                                                           maximum=L.MAX_PX)),
                                        "image width, height (px)", required=True),
                    "K": Field(_K, "true intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                               "(px); used only to simulate the images", required=True),
                    "K_estimated": Field(_K, "intrinsics vsplan believes (planning, "
                                         "estimation, control)", default_note="same as K"),
                    "noise": Field(object_from_dataclass(Noise), "image noise"),
                },
                "the camera",
            ),
            "the camera", required=True,
        ),
        "poses": Field(
            Object(
                {
                    "initial": Field(_POSE, "true camera pose F° where the motion starts",
                                     default_note="required without a robot; with one "
                                     "base·FK(q_initial)·hand_eye, checked if given"),
                    "desired": Field(_POSE, "true camera pose F* to reach", required=True),
                },
                "camera poses in the world frame",
            ),
            "camera poses in the world frame", default_note="required unless `images` are "
            "given (then used only to report errors)",
        ),
        "images": Field(
            Object(
                {
                    "initial": Field(String(nonempty=True), "image taken at F° (PNG)",
                                     required=True),
                    "desired": Field(String(nonempty=True), "image taken at F* (PNG)",
                                     required=True),
                },
                "camera images; paths relative to the scenario file",
            ),
            "measured features come from these images (vsplan.detect)",
            default_note="none: simulated images",
        ),
        "target": Field(
            Object(
                {
                    "spheres": Field(ListOf(_TARGET_SPHERE, max_items=L.MAX_ENTITIES),
                                     "target spheres", default=[]),
                    "points": Field(ListOf(Either(_VEC3, _POINT), max_items=L.MAX_ENTITIES), "target points [x, y, z] in "
                                    "the world frame, or {position, color, size_px}", default=[]),
                },
                "the target: spheres and points (>= 3 spheres, or >= 1 sphere and >= 2 "
                "points, or >= 4 points)",
            ),
            "the target", required=True,
        ),
        "obstacles": Field(
            ListOf(Choice({"box": _BOX, "sphere": _SPHERE}, "an obstacle: {box: ...} or "
                                                             "{sphere: ...}"),
                   max_items=L.MAX_OBSTACLES),
            "solid obstacles in the world frame", default=[],
        ),
        "planner": Field(object_from_dataclass(PlannerConfig), "path planner settings"),
        "estimation": Field(object_from_dataclass(EstimationConfig), "pose estimation settings"),
        "control": Field(object_from_dataclass(ControlConfig), "tracking control settings"),
        "robot": Field(_ROBOT, "eye-in-hand: the camera rides on this arm",
                       default_note="none: a free-flying camera"),
    },
    "A vsplan scenario (docs/design.md §4): lengths in `units`, angles in radians, world frame.",
)


def json_schema() -> dict:
    """The JSON Schema (draft 2020-12) of scenario files, for editors (structure only: the
    geometric checks of validate_scenario cannot be expressed in JSON Schema)."""
    out = _json_schema(SCENARIO_SPEC, title="vsplan scenario",
                       description=SCENARIO_SPEC.doc + " Geometry is checked by `vsplan validate`.")
    return out


def reference_markdown() -> str:
    """The table of every key, its type, default and meaning, then the limits with their
    reasons (Markdown, for docs/scenario.md)."""
    limits = ["| what | bound | why |", "| --- | --- | --- |"]
    limits += [f"| {what} | {bound} | {why} |" for what, bound, why in L.LIMITS]
    return (markdown_table(reference_rows(SCENARIO_SPEC)) + "\n### Limits\n\nChecked by "
            "`vsplan validate` (exit 2, naming the key), so that a valid scenario gives a job "
            "bounded in time and memory (vsplan.limits).\n\n" + "\n".join(limits) + "\n")


# --- building the dataclasses from checked data ----------------------------------------------

def _rotation(d: dict, path: str) -> np.ndarray:
    if "R" in d:
        R = np.array(d["R"], dtype=float)
        try:
            return check_rotation(R)
        except ValueError as exc:
            raise FieldError(f"{path}.R", str(exc)) from None
    return matrix_from_rotvec(d.get("rotvec", (0.0, 0.0, 0.0)))


def _rgb(c) -> tuple | None:
    return None if c is None else tuple(v / 255.0 for v in c)


def _point(p) -> Point:
    if isinstance(p, dict):
        return Point(p["position"], color=_rgb(p.get("color")), size_px=p.get("size_px"))
    return Point(p)


def _pose(data: dict, which: str) -> Pose | None:
    if which not in data.get("poses", {}):
        return None
    return Pose(_rotation(data["poses"][which], f"poses.{which}"), data["poses"][which]["t"])


def _robot(data: dict, source: str) -> RobotSpec | None:
    """The robot section (its model path resolved against the scenario file), or None."""
    if "robot" not in data:
        if "poses" in data and "initial" not in data["poses"]:
            raise FieldError("poses.initial", "required key is missing (it may be omitted "
                             "only with a robot)")
        return None
    units = data.get("units", _default("units"))
    if units not in ROBOT_UNITS:
        raise FieldError("units", f"with a robot must be m, cm or mm (the URDF is in metres), "
                         f"got {units!r}")
    r = data["robot"]
    model = r["model"]
    if model not in ("ur5", "panda") and source and not Path(model).is_absolute():
        model = str(Path(source).parent / model)
    return RobotSpec(
        model=model, base=Pose(_rotation(r["base"], "robot.base"), r["base"]["t"]),
        hand_eye=Pose(_rotation(r["hand_eye"], "robot.hand_eye"), r["hand_eye"]["t"]),
        q_initial=tuple(float(v) for v in r["q_initial"]),
        joint_margin=float(r.get("joint_margin", 0.05)),
        speed_scale=float(r.get("speed_scale", 1.0)), tool=r.get("tool"),
        scale=ROBOT_UNITS[units], planning=r.get("planning", "joints"),
        joint_degree=int(r.get("joint_degree", 4)),
        min_manipulability=float(r.get("min_manipulability", 0.01)),
    )


def _images(data: dict, source: str, images) -> tuple[str, str] | None:
    """Image paths: given ones (command line) as they are, the file's relative to the file."""
    if images is not None:
        return tuple(str(p) for p in images)
    if "images" not in data:
        return None
    base = Path(source).parent if source else Path(".")
    return tuple(str(base / data["images"][k]) for k in ("initial", "desired"))


def _build(data: dict, source: str, images=None) -> Scenario:
    if "poses" not in data and images is None and "images" not in data:
        raise FieldError("poses", "required key is missing (it may be omitted only when "
                         "images are given)")
    cam = data["camera"]
    K = np.array(cam["K"], dtype=float)
    obstacles = []
    for k, (kind, ob) in enumerate(data.get("obstacles", [])):
        if kind == "box":
            obstacles.append(BoxObstacle(np.array(ob["center"], float), np.array(ob["size"], float),
                                         _rotation(ob, f"obstacles[{k}].box")))
        else:
            obstacles.append(SphereObstacle(np.array(ob["center"], float), float(ob["radius"])))
    target = data["target"]
    robot = _robot(data, source)
    initial = _pose(data, "initial")
    if robot is not None:
        from .arm import initial_camera_pose

        initial = initial_camera_pose(robot, initial)  # derived, or checked against FK
    return Scenario(
        name=data.get("name", Path(source).stem if source else "scenario"),
        camera=CameraSpec(
            K=K,
            K_estimated=np.array(cam.get("K_estimated", K), dtype=float),
            width=int(cam["image_size"][0]),
            height=int(cam["image_size"][1]),
            noise=dataclass_from_data(Noise, cam.get("noise", {})),
        ),
        initial=initial,
        desired=_pose(data, "desired"),
        target=Target(
            [Sphere(s["center"], s["radius"], _rgb(s.get("color")))
             for s in target.get("spheres", [])],
            [_point(p) for p in target.get("points", [])],
        ),
        obstacles=tuple(obstacles),
        description=data.get("description", _default("description")),
        units=data.get("units", _default("units")),
        seed=int(data.get("seed", _default("seed"))),
        planner=dataclass_from_data(PlannerConfig, data.get("planner", {})),
        estimation=dataclass_from_data(EstimationConfig, data.get("estimation", {})),
        control=dataclass_from_data(ControlConfig, data.get("control", {})),
        source=str(source),
        images=_images(data, source, images),
        robot=robot,
    )


# --- geometric checks at the two end poses ---------------------------------------------------

_POSES = ("initial", "desired")


def _entity_paths(target: Target) -> list[str]:
    return [f"target.spheres[{i}]" for i in range(len(target.spheres))] + [
        f"target.points[{j}]" for j in range(len(target.points))
    ]


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _check_parts(s: Scenario) -> None:
    """Intrinsics, rotations, image size and settings that depend on each other."""
    for key in ("K", "K_estimated"):
        try:
            check_intrinsics(getattr(s.camera, key))
        except ValueError as exc:
            raise FieldError(f"camera.{key}", str(exc)) from None
    for which in _POSES if s.has_truth else ():
        try:
            check_rotation(getattr(s, which).R)
        except ValueError as exc:
            raise FieldError(f"poses.{which}.R", str(exc)) from None
    for k, ob in enumerate(s.obstacles):
        if ob.kind == "box":
            try:
                check_rotation(ob.R)
            except ValueError as exc:
                raise FieldError(f"obstacles[{k}].box.R", str(exc)) from None
    boxes = any(ob.kind == "box" for ob in s.obstacles)
    if s.planner.solver == "sqpmethod" and (boxes or (s.planner.visibility and s.obstacles)):
        # The planner's separating-plane variables defeat sqpmethod (measured on §4.1).
        raise FieldError("planner.solver", "sqpmethod cannot plan scenes with box obstacles "
                         "or the visibility constraint; use ipopt")
    if not s.control.dt < s.control.duration:
        raise FieldError("control.dt", f"must be less than control.duration = "
                         f"{_fmt(s.control.duration)}, got {_fmt(s.control.dt)}")
    L.check_work(s)


def _check_target(s: Scenario) -> None:
    """Entities that coincide, intersect, or sit inside an obstacle."""
    tgt, paths = s.target, _entity_paths(s.target)
    ns = len(tgt.spheres)
    if not tgt.entities:
        raise FieldError("target", "needs at least one sphere or point (>= 3 spheres, or >= 1 "
                         "sphere and >= 2 points, or >= 4 points)")
    C, r = tgt.centers, tgt.radii
    # Coincidence tolerance relative to the pair's own coordinates, not the scene's largest
    # (one far entity made every other pair "the same centre").
    tol = 1e-9 * (1.0 + np.max(np.abs(C), axis=1))
    for j in range(len(C)):
        for i in range(j):
            d = float(np.linalg.norm(C[i] - C[j]))
            if d <= max(tol[i], tol[j]):
                raise FieldError(paths[j], f"same centre as {paths[i]}")
            if i < ns and j < ns and d < r[i] + r[j]:
                raise FieldError(paths[j], f"intersects {paths[i]} (centre distance {_fmt(d)} < "
                                 f"sum of radii {_fmt(r[i] + r[j])})")
            if i < ns <= j and d <= r[i]:
                raise FieldError(paths[j], f"lies on or inside {paths[i]} (distance {_fmt(d)} <= "
                                 f"radius {_fmt(r[i])}): its image is always inside the sphere's")
    for k, ob in enumerate(s.obstacles):
        for i, path in enumerate(paths):
            d = cons.obstacle_distance(C[i], ob)
            if d < r[i] - tol[i]:
                raise FieldError(path, (
                    f"intersects {s.obstacle_labels[k]} (its centre is {_fmt(d)} from the "
                    f"obstacle, less than its radius {_fmt(r[i])})" if i < ns else
                    f"lies inside {s.obstacle_labels[k]}, {_fmt(-d)} from its surface"))


@dataclass(frozen=True)
class EndMargin:
    """One margin at an end pose: its kind, the field blamed, value and requirement (units of
    docs/design.md §5: length, px, deg), and the message shown when it is violated."""

    kind: str  # clearance | depth | fov | occlusion | occlusion_eq19 | visibility
    pose: str  # initial | desired
    path: str
    value: float
    required: float
    unit: str
    problem: str
    strict: bool = False  # value must be > required (depth: in front of the camera at all)

    @property
    def ok(self) -> bool:
        return self.value > self.required if self.strict else self.value >= self.required

    @property
    def hard_ok(self) -> bool:
        """Within the hard limit (margin 0: in front, inside the image, no overlap or contact)."""
        return self.value > 0 if self.strict else self.value >= 0


_KIND_ORDER = ("clearance", "depth", "fov", "occlusion", "occlusion_eq19", "visibility")
_ROW_ENTITY = re.compile(r"(sphere|point|obstacle ball|obstacle box)\[(\d+)\]")


def _planner_margins(s: Scenario, poses: list[Pose], K) -> tuple:
    """(rows, required, margins (n_rows, len(poses))) of world-frame camera poses with
    intrinsics K, by the planner's own margin function (each margin exists once)."""
    from .planner import pose_margins, problem_from_scenario  # planner imports this module

    return pose_margins(problem_from_scenario(s, Pose.identity(), Pose.identity(), K=K), poses)


def _pose_margins_all(s: Scenario) -> dict[str, list[EndMargin]]:
    """Clearance, depth, field of view (both K), occlusion (eq 19 with point_occlusion: paper)
    and visibility margins at each end pose, in the order they are checked, with the planner's
    requirements and units."""
    poses = {which: getattr(s, which) for which in _POSES}
    paths, m = _entity_paths(s.target), s.planner.margins
    ns = len(s.target.spheres)
    # Per-kind obstacle index (the planner's ball[k] / box[k]) -> index in s.obstacles.
    by_kind = {"obstacle ball": [k for k, ob in enumerate(s.obstacles) if ob.kind != "box"],
               "obstacle box": [k for k, ob in enumerate(s.obstacles) if ob.kind == "box"]}
    rows, need, M = _planner_margins(s, list(poses.values()), s.camera.K)
    M_est = _planner_margins(s, list(poses.values()), s.camera.K_estimated)[2]
    out: dict[str, list[EndMargin]] = {}
    for col, (which, pose) in enumerate(poses.items()):
        at = f"at the {which} pose"
        found: list[tuple] = []  # (sort key, EndMargin)

        def add(key, r, kind, path, value, problem):
            found.append(((_KIND_ORDER.index(kind), *key), EndMargin(
                kind, which, path, float(value), float(need[r]), rows[r].unit, problem,
                strict=kind == "depth")))  # depth: in front of the camera at all

        fov: dict = {}  # (K index, entity) -> (worst px, row)
        for r, row in enumerate(rows):
            ents = [(name, int(i)) for name, i in _ROW_ENTITY.findall(row.name)]
            ent = [i if name == "sphere" else ns + i for name, i in ents if "obstacle" not in name]
            obs = [by_kind[name][i] for name, i in ents if "obstacle" in name]
            d = M[r, col]
            if row.kind == "depth":
                add(ent, r, "depth", paths[ent[0]], d,
                    f"behind the camera {at} (depth of its nearest point z - r = {_fmt(d)})"
                    if d <= 0 else f"only {_fmt(d)} in front of the camera {at}, less than "
                    f"planner.margins.depth = {_fmt(m.depth)}")
            elif row.kind == "fov":
                for key, px in enumerate((d, M_est[r, col])):
                    if (key, ent[0]) not in fov or px < fov[key, ent[0]][0]:
                        fov[key, ent[0]] = (px, r)
            elif row.kind == "occlusion":
                i, j = ent
                add((j, i), r, "occlusion", paths[j], d,
                    f"overlaps {paths[i]} in the image {at} (their viewing cones overlap by "
                    f"{_fmt(-d)} deg)" if d < 0 else
                    f"only {_fmt(d)} deg from {paths[i]} in the image {at}, less than "
                    f"planner.margins.occlusion_deg = {_fmt(m.occlusion_deg)}")
            elif row.kind == "collision":
                less = f", less than planner.margins.clearance = {_fmt(m.clearance)}"
                if obs:
                    label = s.obstacle_labels[obs[0]]
                    problem = (f"inside {label}, {_fmt(-d)} from its surface" if d < 0
                               else f"{_fmt(d)} from {label}{less}")
                else:
                    where = "inside" if d < 0 else f"{_fmt(d)} from the surface of"
                    problem = f"{where} {paths[ent[0]]}{less}"
                add((0, obs[0]) if obs else (1, ent[0]), r, "clearance", f"poses.{which}.t", d,
                    f"camera centre is {problem}")
            elif row.kind == "visibility":
                label = s.obstacle_labels[obs[0]]
                add((obs[0], ent[0]), r, "visibility", paths[ent[0]], d,
                    f"hidden by {label} {at}" if d < 0 else
                    f"its viewing cone passes {_fmt(d)} from {label} {at}, less than "
                    f"planner.margins.visibility = {_fmt(m.visibility)}")
            elif row.kind == "occlusion_eq19":  # not a visibility test, but planned with
                i, j = ent  # (docs/math.md §3): its hard limit 0 holds at the ends too
                add((j, i), r, "occlusion_eq19", paths[j], d,
                    f"fails eq (19) against {paths[i]} {at} ({_fmt(d)} < 0), a hard limit "
                    "with planner.point_occlusion: paper")
        for (key, i), (px, r) in fov.items():
            K, side = ("K", "K_estimated")[key], rows[r].name.rsplit(" ", 1)[1]
            add((key, i), r, "fov", paths[i], px,
                f"{_fmt(-px)} px outside the {side} border of the image {at} with camera.{K}"
                if px < 0 else f"only {_fmt(px)} px inside the {side} border {at} with "
                f"camera.{K}, less than planner.margins.image_px = {_fmt(m.image_px)}")
        margins = [e for _, e in sorted(found, key=lambda f: f[0])]
        if any(e.kind == "depth" and e.value <= 0 for e in margins):
            # image and cone margins are undefined for an entity behind the camera
            margins = [e for e in margins if e.kind in ("clearance", "depth")]
        out[which] = margins
    return out


def end_pose_margins(s: Scenario) -> list[EndMargin]:
    """Every margin the planner requires, evaluated at the initial and the desired pose."""
    margins = _pose_margins_all(s)
    return margins["initial"] + margins["desired"]


def _check_pose(s: Scenario, which: str, margins: list[EndMargin]) -> None:
    # With planner.end_margins: ramp the planner starts from an end pose inside a required
    # margin (the requirement ramps up away from it); only the hard limits are refused.
    strict = s.planner.end_margins == "strict"
    for margin in margins:
        if not (margin.ok if strict else margin.hard_ok):
            raise FieldError(margin.path, margin.problem)
    try:
        check_target_rank(s.target, getattr(s, which))
    except ValueError as exc:
        where = "" if str(exc).startswith("target of") else f" at the {which} pose"
        raise FieldError("target", f"{exc}{where}") from None


def _check_geometry(s: Scenario) -> Scenario:
    """The checks of the end poses; s with the robot's joints at F* (``RobotSpec.q_desired``)."""
    _check_parts(s)
    _check_target(s)
    if not s.has_truth:
        return s  # only the images are known: the end poses are checked after estimation
    if s.robot is not None:  # first: a wrong unit or base shows as F* out of reach
        from .arm import check_reach, initial_camera_pose

        initial_camera_pose(s.robot, s.initial)  # q_initial and F° (a scenario built in code)
        # kept: the joint planner seeds its end joints with them (one IK search, not two)
        s = replace(s, robot=replace(s.robot, q_desired=check_reach(s.robot, s.desired)))
    margins = _pose_margins_all(s)
    for which in _POSES:
        _check_pose(s, which, margins[which])
    return s


# --- public API --------------------------------------------------------------------------------

def scenario_from_dict(data, source: str = "", images=None) -> Scenario:
    """Validate plain data (as loaded from YAML/JSON) and build the Scenario; ScenarioError.

    images: (initial, desired) image files that replace the file's `images` (command line).
    """
    ctx = Ctx()
    try:
        if data is None:
            raise FieldError("", "the scenario is empty (expected a mapping with name, camera, "
                             "poses, target, ...)")
        checked = check(SCENARIO_SPEC, data, "", ctx)
        scenario = _check_geometry(_build(checked, source, images))
    except FieldError as exc:
        line = exc.line if exc.line is not None else ctx.line_for(exc.path)
        raise ScenarioError(exc.path, exc.problem, line, str(source)) from None
    return scenario


MAX_FILE_BYTES = 2**19  # 512 KiB; a scenario at the count limits is ~ 30 KB (docs/scenario.md)


FIFO_WAIT_S = 2.0  # how long a named pipe's writer may take to open it


def open_input(path):
    """An input file opened for binary reading without waiting forever for a writer: a named
    pipe is opened non-blocking and given FIFO_WAIT_S s for its writer to come (OSError after
    that: blocking, a pipe nobody writes to hung the tool); a pipe, <(...), /dev/stdin read as
    before (the reads block again)."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        if stat.S_ISFIFO(os.fstat(fd).st_mode):
            poller = select.poll()
            poller.register(fd, select.POLLIN)
            if not poller.poll(FIFO_WAIT_S * 1000):
                raise OSError(f"no writer opened the named pipe within {FIFO_WAIT_S:g} s")
        os.set_blocking(fd, True)
        return open(fd, "rb")  # IsADirectoryError for a directory, which os.open opens
    except OSError:
        os.close(fd)
        raise


def read_source(path, kind: str = "a scenario file") -> bytes:
    """The bytes of a scenario file (or another input `kind`), read once (so pipes and
    /dev/stdin work) and at most MAX_FILE_BYTES of them; ScenarioError when it cannot be read
    or is larger."""
    path = str(path)
    try:
        with open_input(path) as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError("", f"cannot read the file: {exc.strerror or exc}", source=path) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError("", f"the file is larger than {MAX_FILE_BYTES} bytes, the limit "
                            f"of {kind}", source=path)
    return raw


def scenario_from_bytes(raw: bytes, source: str = "", images=None) -> Scenario:
    """Parse (UTF-8 YAML), validate and build a scenario from a file's bytes (images as in
    load_scenario); ScenarioError."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError("", f"cannot read the file: not UTF-8 text ({exc.reason} at byte "
                            f"{exc.start})",
                            source=source) from None
    try:
        data = load_yaml(text)
    except FieldError as exc:
        raise ScenarioError(exc.path, exc.problem, exc.line, source, exc.column) from None
    return scenario_from_dict(data, source=source, images=images)


def load_scenario(path, images=None) -> Scenario:
    """Read, validate and build a scenario from a YAML file; ScenarioError on any problem.

    images: (initial, desired) image files overriding the file's `images` key.
    """
    return scenario_from_bytes(read_source(path), str(path), images)


def validate_scenario(s: Scenario) -> Scenario:
    """Check a scenario built in code with the same rules as a file; returns it (with the
    robot's joints at F*, ``RobotSpec.q_desired``) or raises."""
    try:
        _check_parts(s)
        check(SCENARIO_SPEC, scenario_to_dict(s, rotations="R"))
        return _check_geometry(s)
    except FieldError as exc:
        raise ScenarioError(exc.path, exc.problem, exc.line, s.source) from None


def _plain(x):
    return np.asarray(x, dtype=float).tolist()


def _rotation_dict(R, rotations: str) -> dict:
    return {"R": _plain(R)} if rotations == "R" else {"rotvec": _plain(rotvec_from_matrix(R))}


def _look_dict(e) -> dict:
    """The color (as "#rrggbb") and size_px keys of an entity, those that are set."""
    out = {}
    if e.color is not None:
        out["color"] = "#" + "".join(f"{int(round(255 * v)):02x}" for v in e.color)
    if getattr(e, "size_px", None) is not None:
        out["size_px"] = float(e.size_px)
    return out


def scenario_to_dict(s: Scenario, rotations: str = "rotvec") -> dict:
    """The plain-data form of a scenario with every key written (rotations as rotvec or R)."""
    def pose(p: Pose) -> dict:
        return {**_rotation_dict(p.R, rotations), "t": _plain(p.t)}

    obstacles = []
    for ob in s.obstacles:
        if ob.kind == "box":
            obstacles.append({"box": {"center": _plain(ob.center), "size": _plain(ob.size),
                                      **_rotation_dict(ob.R, rotations)}})
        else:
            obstacles.append({"sphere": {"center": _plain(ob.center), "radius": float(ob.radius)}})
    return {
        "name": s.name,
        "description": s.description,
        "units": s.units,
        "seed": int(s.seed),
        "camera": {
            "image_size": [int(s.camera.width), int(s.camera.height)],
            "K": _plain(s.camera.K),
            "K_estimated": _plain(s.camera.K_estimated),
            "noise": data_from_dataclass(s.camera.noise),
        },
        **({"poses": {"initial": pose(s.initial), "desired": pose(s.desired)}}
           if s.has_truth else {}),
        **({"images": {"initial": s.images[0], "desired": s.images[1]}} if s.images else {}),
        "target": {
            "spheres": [{"center": _plain(e.center), "radius": float(e.radius),
                         **_look_dict(e)} for e in s.target.spheres],
            "points": [{"position": _plain(e.center), **_look_dict(e)} if _look_dict(e)
                       else _plain(e.center) for e in s.target.points],
        },
        "obstacles": obstacles,
        "planner": data_from_dataclass(s.planner),
        "estimation": data_from_dataclass(s.estimation),
        "control": data_from_dataclass(s.control),
        **({"robot": _robot_dict(s.robot, rotations)} if s.robot is not None else {}),
    }


def _robot_dict(r: RobotSpec, rotations: str) -> dict:
    frame = lambda p: {**_rotation_dict(p.R, rotations), "t": _plain(p.t)}  # noqa: E731
    return {"model": r.model, **({"tool": r.tool} if r.tool else {}), "base": frame(r.base),
            "hand_eye": frame(r.hand_eye), "q_initial": _plain(r.q_initial),
            "joint_margin": float(r.joint_margin), "speed_scale": float(r.speed_scale),
            "planning": r.planning, "joint_degree": int(r.joint_degree),
            "min_manipulability": float(r.min_manipulability)}


def scenario_yaml(data: dict, comments: bool = True, header: str = "") -> str:
    """YAML text of plain scenario data, every key annotated with its meaning when comments."""
    lines = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []
    lines += commented_yaml(SCENARIO_SPEC, data, comments=comments)
    return "\n".join(lines) + "\n"


def write_text_atomic(path, text: str) -> None:
    """Write text to path atomically (a temporary file in the same directory + os.replace)."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_bytes_atomic(path, data: bytes) -> None:
    """Write bytes to path atomically (a temporary file in the same directory + os.replace).

    A symlink's target is replaced, not the link; a device or FIFO (/dev/stdout) is written in
    place (renaming over it would replace the device node); a directory is an
    IsADirectoryError."""
    path = Path(path)
    if path.exists() and not path.is_file():  # (through links: /dev/stdout is one)
        if path.is_dir():
            raise IsADirectoryError(errno.EISDIR, "is a directory", str(path))
        with open(path, "wb") as f:
            f.write(data)
        return
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        # mkstemp makes the file 0600; a result or scenario file is an ordinary file.
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else 0o644)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def dump_scenario(s: Scenario, path, comments: bool = True) -> None:
    """Write a scenario as YAML (every key, annotated) atomically; load_scenario reads it back."""
    header = f"vsplan {__version__} scenario" + (f" (from {s.source})" if s.source else "")
    write_text_atomic(path, scenario_yaml(scenario_to_dict(s), comments, header))


# --- starter file ------------------------------------------------------------------------------

_STARTER_HEADER = """\
A vsplan scenario. Check it with `vsplan validate FILE`; every key is listed with its meaning.
Lengths are in `units`, angles in radians; poses are (R, t) with R camera->world and t the
camera centre in the world (docs/design.md §3). Optional keys may be deleted: they then take the
defaults written here. `vsplan schema > scenario.schema.json` gives editors completion."""


def starter_data(name: str) -> dict:
    """A small valid scenario (three spheres and a box beside the route) with every key."""
    return {
        "name": name,
        "description": "Starter scene: three spheres seen from two poses, one box obstacle.",
        "units": "mm",
        "seed": 0,
        "camera": {
            "image_size": [800, 600],
            "K": [[400.0, 0.0, 400.0], [0.0, 400.0, 300.0], [0.0, 0.0, 1.0]],
            "K_estimated": [[410.0, 0.0, 405.0], [0.0, 380.0, 305.0], [0.0, 0.0, 1.0]],
            "noise": data_from_dataclass(Noise(std_px=0.5, clip_px=1.0)),
        },
        "poses": {
            "initial": {"rotvec": [0.0, 0.6, 0.2], "t": [-15.0, 4.0, 5.0]},
            "desired": {"rotvec": [0.0, 0.0, 0.0], "t": [0.0, 0.0, 0.0]},
        },
        "target": {
            "spheres": [{"center": [-6.0, 2.0, 22.0], "radius": 2.0},
                        {"center": [4.0, -3.0, 25.0], "radius": 2.0},
                        {"center": [5.0, 5.0, 20.0], "radius": 1.5}],
            "points": [],
        },
        "obstacles": [{"box": {"center": [-12.0, -12.0, 8.0], "size": [6.0, 4.0, 6.0],
                               "rotvec": [0.0, 0.0, 0.3]}}],
        "planner": data_from_dataclass(PlannerConfig()),
        "estimation": data_from_dataclass(EstimationConfig()),
        "control": data_from_dataclass(ControlConfig()),
    }


def starter_yaml(name: str) -> str:
    """The commented starter scenario written by `vsplan init NAME` (it validates)."""
    return scenario_yaml(starter_data(name), header=_STARTER_HEADER)
