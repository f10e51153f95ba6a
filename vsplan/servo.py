"""Closed-loop IBVS: tracking the planned image trajectories, and the plain-IBVS baseline.

The simulated camera is the true one: true pose in the world, motion by the commanded twist
integrated exactly on SE(3), features measured with the true K and image noise and normalized
with K_estimated (``imaging``). The controller sees only those measurements and the plan.
Tracking is the paper's eq (28) with w = 1 - exp(-lambda2 t) (docs/math.md §8), then a
regulation phase to the measured desired features s* until the camera settles; the baseline
is plain IBVS from F° to s*. Twists (v, w) are in the camera frame, features in normalized
coordinates, feature errors and the settling test in pixels of K_estimated.

A run stops unsuccessful when an entity leaves the true image or the camera does not settle.
The executed true poses are checked against the true scene with the planner's margins
(``planner.pose_margins``): below 0 is a violation, below the safety margin a shortfall.
Per-step numbers come from ``vsplan.fastpath`` unless ``fast=False``. With a robot the camera
rides on the arm (``arm_servo``): twists become joint rates, a joint limit stops the run.
Design, gains and settling: docs/design.md §9; speed: docs/performance.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from statistics import NormalDist

import numpy as np

from . import fastpath
from .camera import check_intrinsics, frustum_planes
from .constraints import image_margins_px
from .geometry import Pose, PoseView, camera_from_parent, integrate_twist, pose_error
from .imaging import clipped_normal_std, measure_scenario, pixel_error_matrix
from .scenario import ControlConfig, Scenario
from .target import Target, interaction_at, interaction_from_centers

INTERACTIONS = ("current", "planned")
SETTLE_WINDOW_S = 1.0  # averaging window of the settling test (s)
SETTLE_P = 0.01  # chance that a camera at rest exceeds the settling floor in one window
SETTLE_TIME_CONSTANTS = 3.0  # the floor must hold this many loop time constants 1/gain
PHASES = ("track", "regulate", "ibvs")


# --- control law ---------------------------------------------------------------------------------

def path_parameter(t, lambda2: float):
    """w(t) = 1 - exp(-lambda2 t) (dimensionless) for time t (s), scalar or array."""
    return 1.0 - np.exp(-lambda2 * np.asarray(t, dtype=float))


def control_twist(s, s_ref, L, lambda1: float, ds_ref_dt=None, weight=None) -> np.ndarray:
    """Camera twist (v, w), camera frame: -lambda1 L^+ (s - s_ref) [+ L^+ ds_ref/dt] (eq 28).

    s, s_ref, ds_ref_dt: (m,) normalized features and their rate (1/s); L: (m, 6). weight:
    (m, m) G; the law is then solved in the weighted space, L^+ := (G L)^+ G (G = W of
    ``imaging.pixel_error_matrix`` makes it a least-squares fit in pixels).
    """
    L = np.asarray(L, dtype=float)
    if weight is None:
        Lp = np.linalg.pinv(L)
    else:
        G = np.asarray(weight, dtype=float)
        Lp = np.linalg.pinv(G @ L) @ G
    twist = -lambda1 * Lp @ (np.asarray(s, dtype=float) - np.asarray(s_ref, dtype=float))
    if ds_ref_dt is not None:
        twist = twist + Lp @ np.asarray(ds_ref_dt, dtype=float)
    return twist


def centers_from_depths(target: Target, s, depths) -> np.ndarray:
    """Camera-frame centres (n, 3) from measured features s and given depths z0 (n,).

    Sphere: x0 = xc D / z0, y0 = yc D / z0 with D = z0^2 - r^2 (inverse of the centroid
    xc = x0 z0 / D, docs/math.md §1); point: Z (x, y, 1). Length units of the depths.
    """
    s = np.asarray(s, dtype=float)
    out = []
    for e, sl, z in zip(target.entities, target.feature_slices(), np.asarray(depths, float)):
        x, y = s[sl][0], s[sl][1]
        if e.radius > 0:
            D = z * z - e.radius**2
            out.append([x * D / z, y * D / z, z])
        else:
            out.append([z * x, z * y, z])
    return np.array(out, dtype=float).reshape(-1, 3)


@dataclass(frozen=True)
class GoalImage:
    """s*, the mean of `frames` measured images at the true F* (normalized, K_estimated), and
    std_px (m,): the noise of one image per feature in pixels of ``pixel_error_matrix`` (the
    frames' sample std; the model's clipped std on every row when there is one frame).
    pose_std: predicted 1-sigma (translation length, rotation deg) of the pose that fits s*
    best, or None when no estimate of F* was given."""

    s: np.ndarray
    std_px: np.ndarray
    frames: int
    pose_std: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        return {"frames": self.frames, "std_px_min": float(self.std_px.min()),
                "std_px_max": float(self.std_px.max()),
                "pose_std_translation": None if self.pose_std is None else self.pose_std[0],
                "pose_std_rotation_deg": None if self.pose_std is None else self.pose_std[1]}


def _goal_noise(scenario: Scenario, shots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s*, std_px per feature) of the images `shots` (k, m)."""
    mean = shots.mean(axis=0)
    sigma = clipped_normal_std(scenario.camera.noise)
    if len(shots) > 1 and sigma > 0:
        W = pixel_error_matrix(scenario.target, scenario.camera.K_estimated, mean)
        # A floor on each row's std: a row that happened not to vary must not get all the weight.
        return mean, np.maximum(((shots - mean) @ W.T).std(axis=0, ddof=1), 1e-2 * sigma)
    return mean, np.full(mean.size, sigma)


def goal_pose_std(scenario: Scenario, desired: Pose, s, std_px) -> tuple[float, float]:
    """Predicted 1-sigma (length, deg) of the pose fitted to ONE image of noise std_px at the
    (estimated) desired pose: the weighted least-squares covariance (J^T J)^-1 of J = L in
    units of the noise; an average of k images divides both by sqrt(k)."""
    W = pixel_error_matrix(scenario.target, scenario.camera.K_estimated, s)
    J = (W @ interaction_at(scenario.target, desired)) / np.asarray(std_px)[:, None]
    C = np.linalg.pinv(J.T @ J)
    return float(np.sqrt(np.trace(C[:3, :3]))), float(np.degrees(np.sqrt(np.trace(C[3:, 3:]))))


def desired_image(scenario: Scenario, first=None, frames: int = 1, rng_or_seed=None, *,
                  estimate: tuple[Pose, Pose] | None = None) -> GoalImage:
    """The goal image of IBVS: measured images at the true F*, averaged.

    first: (m,) an image already taken there (e.g. Estimate.s_desired), counted as one frame;
    the others are drawn with rng_or_seed. frames: how many at least. estimate: (F°, F*) as
    estimated; with it, images are added until s* fixes F* to control.goal_accuracy_pct of the
    distance travelled and goal_accuracy_deg (1 sigma, ``goal_pose_std``), at most
    control.max_desired_frames. The final pose of IBVS is no better than its goal image.
    """
    frames = int(frames)
    if frames < 1:
        raise ValueError(f"control.desired_frames must be >= 1, got {frames}")
    rng = _rng(rng_or_seed)
    shots = [np.asarray(first, dtype=float)] if first is not None else []
    kernel = _FastStep(scenario)  # the numbers of measure_scenario, faster (tests/test_fastpath.py)

    def take(k: int) -> np.ndarray:
        while len(shots) < k:
            why, s = kernel.observe(scenario.desired.R, scenario.desired.t, rng)
            if why is not None:
                raise ValueError(f"the goal image at F*: {why}")
            shots.append(s)
        return np.array(shots[:k])

    mean, std = _goal_noise(scenario, take(frames))
    if estimate is None or not np.all(std > 0):
        return GoalImage(mean, std, frames)
    cfg = scenario.control
    sd_t, sd_r = goal_pose_std(scenario, estimate[1], mean, std)
    travel = float(np.linalg.norm(estimate[1].t - estimate[0].t))
    need = max((sd_t / (cfg.goal_accuracy_pct / 100.0 * travel)) ** 2 if travel > 0 else 0.0,
               (sd_r / cfg.goal_accuracy_deg) ** 2)
    n = int(min(max(frames, math.ceil(need)), max(frames, cfg.max_desired_frames)))
    if n > frames:
        mean, std = _goal_noise(scenario, take(n))
    return GoalImage(mean, std, n, (sd_t / math.sqrt(n), sd_r / math.sqrt(n)))


def desired_features(scenario: Scenario, first=None, frames: int = 1, rng_or_seed=None) -> np.ndarray:
    """s* of ``desired_image`` alone (m,)."""
    return desired_image(scenario, first, frames, rng_or_seed).s


# --- settling ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SettleTest:
    """When a regulated camera counts as settled (docs/design.md, "Settling"), pixels and steps.

    Settled: every feature's |mean of W (s - s*)| over the last window_steps stays below its
    noise floor floor_px[i] for hold_steps in a row. The floors come from the noise model
    (tol_px, the scenario's, is the floor of a feature measured without noise);
    the hold of three loop time constants means the error is no longer decreasing: what was
    left of it when it first reached the floor has decayed to exp(-3) = 5 %.
    """

    floor_px: np.ndarray  # (m,)
    window_steps: int
    hold_steps: int

    def to_dict(self) -> dict:
        return {"floor_px_min": float(self.floor_px.min()), "floor_px_max": float(self.floor_px.max()),
                "window_s": SETTLE_WINDOW_S, "window_steps": self.window_steps,
                "hold_steps": self.hold_steps, "p": SETTLE_P}


def _floors(test: SettleTest) -> str:
    lo, hi = float(test.floor_px.min()), float(test.floor_px.max())
    return f"floor {hi:.3g} px" if hi - lo <= 1e-3 * hi else f"floors {lo:.3g}-{hi:.3g} px"


def settle_test(std_px, frames: int, dt: float, gain: float, tol_px: float) -> SettleTest:
    """The settling test for features of one-image noise std_px (m,), s* averaged over `frames`.

    gain (1/s) and dt (s) are the loop's. At rest the window mean of one pixel error carries
    the s* noise (std^2 / frames), the window's own measurement noise (std^2 / n) and the
    camera's noise-driven jitter (a first-order loop x' = (1 - g dt) x - g dt n has variance
    g dt std^2 / 2): independent, so their variances add. The max over m features stays below
    z times its std with probability 1 - SETTLE_P for z = Phi^-1(1 - SETTLE_P / 2m).
    """
    std = np.asarray(std_px, dtype=float)
    n = max(1, int(round(SETTLE_WINDOW_S / dt)))
    z = NormalDist().inv_cdf(1.0 - SETTLE_P / (2.0 * max(std.size, 1)))
    floor = z * std * math.sqrt(1.0 / max(int(frames), 1) + 1.0 / n + gain * dt / 2.0)
    hold = max(n, int(math.ceil(SETTLE_TIME_CONSTANTS / (gain * dt))))
    return SettleTest(np.where(floor > 0, floor, tol_px), n, hold)


# --- execution check -----------------------------------------------------------------------------

def row_group(name: str) -> str:
    """The entities (or entity/obstacle pair) a margin row is about: 'fov sphere[0] left' ->
    'sphere[0]', 'occlusion sphere[0]/point[1] (eq 19)' -> 'sphere[0]/point[1]'."""
    kind, _, rest = name.partition(" ")
    rest = rest.replace(" (eq 19)", "")
    if kind == "fov":
        rest = rest.rsplit(" ", 1)[0]
    return rest


@dataclass(frozen=True)
class ExecutionCheck:
    """Margins of executed true poses against the true scene, per row and over time."""

    names: tuple  # row names (planner.Row.name)
    kinds: tuple  # row kinds
    units: tuple
    required: np.ndarray = field(repr=False)  # (n_rows,)
    margins: np.ndarray = field(repr=False)  # (n_rows, n_steps), row units
    times: np.ndarray = field(repr=False)  # (n_steps,) s
    violations: list  # margin < 0
    shortfalls: list  # 0 <= margin < required

    def min_margin(self) -> dict:
        """Kind -> minimum margin over all rows and steps (units of docs/design.md §5)."""
        out = {}
        for kind in dict.fromkeys(self.kinds):
            rows = [i for i, k in enumerate(self.kinds) if k == kind]
            out[kind] = float(np.min(self.margins[rows])) if self.margins.size else None
        return out

    def kind_margins(self) -> dict:
        """Kind -> (n_steps,) minimum over that kind's rows at each step."""
        out = {}
        for kind in dict.fromkeys(self.kinds):
            rows = [i for i, k in enumerate(self.kinds) if k == kind]
            out[kind] = self.margins[rows].min(axis=0)
        return out


def _events(names, kinds, units, margins, times, threshold) -> list[dict]:
    """Rows whose margin falls below threshold (n_rows,): first time, worst value and time."""
    out = []
    for i, name in enumerate(names):
        below = np.flatnonzero(margins[i] < threshold[i])
        if below.size == 0:
            continue
        j = int(np.argmin(margins[i]))
        out.append({
            "constraint": name, "kind": kinds[i], "entities": row_group(name).split("/"),
            "unit": units[i], "first_time_s": float(times[below[0]]),
            "worst_margin": float(margins[i, j]), "worst_time_s": float(times[j]),
            "required": float(threshold[i]) if threshold[i] > 0 else 0.0,
            "duration_s": float(below.size * (times[1] - times[0])) if len(times) > 1 else 0.0,
        })
    return sorted(out, key=lambda v: v["first_time_s"])


def check_execution(scenario: Scenario, times, poses) -> ExecutionCheck:
    """Margins of true camera poses (world frame) against the true scene (true K, geometry)."""
    from .planner import pose_margins, problem_from_scenario  # the planner pulls in the NLP

    problem = problem_from_scenario(scenario, Pose.identity(), scenario.desired, K=scenario.camera.K)
    # Judge point/sphere occlusion by the viewing cones (docs/math.md §3 g_p), whatever form the
    # planner was asked to use: eq (19) is neither necessary nor sufficient.
    problem = replace(problem, config=replace(problem.config, point_occlusion="cone"))
    rows, required, M = pose_margins(problem, list(poses))
    M = np.where(np.isnan(M), -np.inf, M)
    times = np.asarray(times, dtype=float)
    names = tuple(r.name for r in rows)
    kinds = tuple(r.kind for r in rows)
    units = tuple(r.unit for r in rows)
    zero = np.zeros(len(rows))
    viol = _events(names, kinds, units, M, times, zero)
    phys = {v["constraint"] for v in viol}
    short = [v for v in _events(names, kinds, units, M, times, required) if v["constraint"] not in phys]
    return ExecutionCheck(names, kinds, units, required, M, times, viol, short)


def describe_event(v: dict, units: str = "") -> str:
    """'occlusion sphere[0]/sphere[1]: worst -3.1 deg at t=4.20 s (from t=2.10 s)'.

    units: the scenario's length unit, shown instead of 'length' when given.
    """
    unit = units if (units and v["unit"] == "length") else v["unit"]
    return (f"{v['constraint']}: worst {v['worst_margin']:.3g} {unit} at "
            f"t={v['worst_time_s']:.2f} s (from t={v['first_time_s']:.2f} s)")


# --- simulation ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Execution:
    """A simulated closed-loop run: every step recorded, the outcome and the check.

    Row k: time t[k] (s), path parameter w[k] (nan for the baseline), true camera pose
    (R[k], tvec[k]) in the world, the twist (v, w) commanded from that pose (camera frame,
    length/s and rad/s; zero on the last row), measured features s_meas[k] and the reference
    s_ref[k] the controller used (s_p(w) while tracking, s* while regulating), phase[k] index
    into PHASES.
    """

    kind: str  # tracking | baseline
    success: bool
    reason: str
    settled: bool
    t: np.ndarray = field(repr=False)
    w: np.ndarray = field(repr=False)
    R: np.ndarray = field(repr=False)  # (n, 3, 3)
    tvec: np.ndarray = field(repr=False)  # (n, 3)
    twist: np.ndarray = field(repr=False)  # (n, 6)
    s_meas: np.ndarray = field(repr=False)  # (n, m)
    s_ref: np.ndarray = field(repr=False)  # (n, m)
    phase: np.ndarray = field(repr=False)  # (n,) int
    feature_error_px: np.ndarray = field(repr=False)  # (n,) max |W (s - s*)| per step
    final_translation_error: float
    final_rotation_error_deg: float
    final_feature_error_px: float  # settling-window mean, the stopping test's value
    final_feature_error_px_last: float  # the last measurement alone
    initial_distance: float  # |t(F°) - t(F*)|, true, length
    target_distance: float  # |mean entity centre - t(F*)|, true, length
    settle_time_s: float | None
    check: ExecutionCheck | None
    options: dict
    lost: dict | None = None  # {time_s, entity, reason} when features were lost
    joints: object = None  # arm_servo.JointRun when executed through the arm, else None

    @property
    def steps(self) -> int:
        return int(len(self.t))

    def pose(self, k: int) -> Pose:
        """True camera pose (world) at step k."""
        return Pose(self.R[k], self.tvec[k])

    @property
    def violations(self) -> list:
        return self.check.violations if self.check else []

    def relative_translation_error(self) -> tuple[float, str]:
        """(final translation error / basis, basis name): the distance travelled, or the
        target's distance from F* when the camera only turns (travel < 1e-3 of it)."""
        if self.initial_distance > 1e-3 * self.target_distance:
            return self.final_translation_error / self.initial_distance, "distance travelled"
        return self.final_translation_error / self.target_distance, "target distance"

    def min_margin(self) -> dict:
        return self.check.min_margin() if self.check else {}

    def tracking_error_px(self, K_estimated, target: Target, phase: str = "track") -> np.ndarray:
        """(n_phase,) max pixel deviation |W (s_meas - s_ref)| at the steps of a phase."""
        sel = np.flatnonzero(self.phase == PHASES.index(phase))
        out = np.empty(sel.size)
        for i, k in enumerate(sel):
            W = pixel_error_matrix(target, K_estimated, self.s_ref[k])
            out[i] = np.max(np.abs(W @ (self.s_meas[k] - self.s_ref[k])))
        return out

    def to_dict(self) -> dict:
        """The 'tracking' / 'baseline' section of result.json (docs/design.md §5)."""
        chk = self.check
        margins = ({n: float(np.min(chk.margins[i])) for i, n in enumerate(chk.names)}
                   if chk is not None and chk.margins.size else {})
        return {
            "success": self.success, "reason": self.reason, "settled": self.settled,
            "steps": self.steps, "duration_s": float(self.t[-1]) if self.steps else 0.0,
            "settle_time_s": self.settle_time_s,
            "final_translation_error": self.final_translation_error,
            "final_translation_error_relative": self.relative_translation_error()[0],
            "final_translation_error_relative_to": self.relative_translation_error()[1],
            "initial_distance": self.initial_distance,
            "target_distance": self.target_distance,
            "final_rotation_error_deg": self.final_rotation_error_deg,
            "final_feature_error_px": self.final_feature_error_px,
            "final_feature_error_px_last": self.final_feature_error_px_last,
            "min_margin": {**self.min_margin(),
                           **(self.joints.min_margins() if self.joints is not None else {})},
            "margins": margins,
            "violations": list(chk.violations) if chk else [],
            "shortfalls": list(chk.shortfalls) if chk else [],
            "lost": self.lost,
            "arm": self.joints.to_dict(self.t) if self.joints is not None else None,
            "options": dict(self.options),
        }


@dataclass(frozen=True)
class _Phase:
    name: str
    duration: float
    reference: object  # (k, t): step index, time (s, global) -> (w, s_ref, ds_ref_dt or None)
    centers: object  # (k, s, from_depths) -> camera-frame centres (n, 3) for L^
    settle: bool  # stop when settled (else run for the full duration)
    gain: float  # feedback gain of this phase (1/s)
    noise_weighted: bool = False  # control law and settling floors in units of the goal's noise
    joints: object = None  # k -> (q_ref, dq_ref/dt): planned joints for a redundant arm, or None


def _lost(scenario: Scenario, pose: Pose, planes: np.ndarray) -> str | None:
    """Why the true image of some entity is not fully usable at pose, or None."""
    tgt = scenario.target
    C = camera_from_parent(pose, tgt.centers)
    inside = C @ planes.T - tgt.radii[:, None]  # >= 0 <=> inside the image (docs/math.md §2)
    bad = np.flatnonzero(inside.min(axis=1) < 0)
    if bad.size == 0:
        return None
    i = int(bad[0])
    lab = tgt.labels[i]
    if not C[i, 2] > tgt.radii[i]:
        return f"{lab} is not in front of the camera (z = {C[i, 2]:.3g})"
    cam = scenario.camera
    px = image_margins_px(cam.K, cam.width, cam.height, C[i:i + 1], tgt.radii[i:i + 1])[0]
    side = ("left", "right", "top", "bottom")[int(np.argmin(px))]
    return f"{lab} left the image ({side} border, {float(np.min(px)):.3g} px)"


class _FormulaStep:
    """One control step's formulas as the library writes them (CasADi features, Pose checks).

    The reference path: ``fast=False`` runs it; ``_FastStep`` must give the same numbers.
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        cam = scenario.camera
        self.planes = frustum_planes(cam.K, cam.width, cam.height)

    def observe(self, R, t, rng):
        """(why the features are lost or None, measured features or None) at the true pose."""
        pose = Pose(R, t)
        why = _lost(self.scenario, pose, self.planes)
        if why is not None:
            return why, None
        return None, measure_scenario(self.scenario, pose, rng)

    def centers_from_depths(self, s, depths):
        return centers_from_depths(self.scenario.target, s, depths)

    def twist(self, s, s_ref, C, gain, ds_dt, row_weight=None):
        tgt = self.scenario.target
        L = interaction_from_centers(tgt, C)
        G = pixel_error_matrix(tgt, self.scenario.camera.K_estimated, s_ref)
        if row_weight is not None:
            G = row_weight[:, None] * G
        return control_twist(s, s_ref, L, gain, ds_dt, G)

    def step(self, R, t, twist, dt):
        pose = integrate_twist(Pose(R, t), twist, dt)
        return pose.R, pose.t


class _FastStep(_FormulaStep):
    """The same step with the numpy twins of ``vsplan.fastpath`` (held equal by its tests)."""

    def __init__(self, scenario: Scenario):
        super().__init__(scenario)
        tgt, cam = scenario.target, scenario.camera
        self.centers_world = tgt.centers
        self.radii = tgt.radii
        self.n_spheres = len(tgt.spheres)
        self.measurer = None
        if scenario.estimation.measurement == "analytic":
            noise = cam.noise
            self.measurer = fastpath.AnalyticMeasurer(tgt, cam.K, cam.K_estimated,
                                                      noise.std_px, noise.clip_px)
        # pixel_error_matrix: constant A blocks, sphere-size rows filled per reference.
        m = tgt.feature_size
        self.G0 = pixel_error_matrix(tgt, cam.K_estimated, np.ones(m))
        self.size_rows = np.array([sl.start + 2 for sl, e in zip(tgt.feature_slices(), tgt.entities)
                                   if e.feature_size == 3], dtype=int)
        Ke = check_intrinsics(cam.K_estimated)
        self.f = float(np.sqrt(Ke[0, 0] * Ke[1, 1]))
        self.x_rows = [sl.start for sl in tgt.feature_slices()]
        self.radii2 = (self.radii**2).tolist()
        self._G = (None, None)  # (s_ref, G) of the last call: s_ref is often constant

    def observe(self, R, t, rng):
        C = (self.centers_world - t) @ R
        inside = C @ self.planes.T - self.radii[:, None]  # as _lost (docs/math.md §2)
        if not inside.min() >= 0:  # lost (or not finite): the formula path says why
            return super().observe(R, t, rng)
        if self.measurer is None:
            return None, measure_scenario(self.scenario, Pose(R, t), rng)
        return None, self.measurer.measure(C, rng)

    def centers_from_depths(self, s, depths):
        # in floats: a few entities, and the same operations as the array form
        s = s.tolist()
        out = []
        for i, r2, z in zip(self.x_rows, self.radii2, np.asarray(depths, dtype=float).tolist()):
            scale = (z * z - r2) / z if r2 > 0 else z
            out.append((s[i] * scale, s[i + 1] * scale, z))
        return np.array(out, dtype=float).reshape(-1, 3)

    def twist(self, s, s_ref, C, gain, ds_dt, row_weight=None):
        last, G = self._G
        if last is not s_ref:  # s* is one object while regulating; s_p(w) new each step
            G = fastpath.pixel_weights(self.G0, self.size_rows, self.f, s_ref)
            self._G = (s_ref, G)
        if row_weight is not None:
            G = row_weight[:, None] * G
        L = fastpath.interaction_matrix(self.radii, self.n_spheres, C)
        return fastpath.weighted_twist(s - s_ref, L, G, gain, ds_dt)

    def step(self, R, t, twist, dt):
        return fastpath.se3_step(R, t, twist, dt)


def _simulate(scenario: Scenario, phases: list, goal: GoalImage, rng, cfg: ControlConfig,
              kind: str, options: dict, fast: bool = True, arm: bool = False) -> Execution:
    """Run the phases from the true F°; record every step; check against the true scene.

    arm: the camera rides on scenario.robot (``arm_servo.ArmDrive``): each twist becomes joint
    rates, the pose is FK of the joints, and a command past a position limit stops the run.

    A noise-weighted phase solves its control law in units of the goal's noise (rows weighted
    by 1 / goal.std_px): at rest the loop then fits the pose to the noisy s* by weighted least
    squares, which on small targets halves the final pose error of a fit in pixels. Other
    phases fit in pixels, and their settling floors take the model's noise on every row.
    """
    s_star = goal.s
    tgt, cam = scenario.target, scenario.camera
    K_est = cam.K_estimated
    kernel = _FastStep(scenario) if fast else _FormulaStep(scenario)
    W_star = pixel_error_matrix(tgt, K_est, s_star)
    m = tgt.feature_size
    rec = {k: [] for k in ("t", "w", "R", "tvec", "twist", "s_meas", "s_ref", "phase", "err",
                           "q", "dq", "sigma", "ratio")}
    R, tv = scenario.initial.R, scenario.initial.t
    drive, stop = None, None
    if arm:
        from .arm_servo import ArmDrive

        drive = ArmDrive(scenario)
        R, tv = drive.R, drive.t  # FK(q_initial)·hand_eye, = F° to 1e-6 (scenario validation)
        zero_dq = np.zeros(drive.robot.n)
    t, k = 0.0, 0
    success, settled, reason, settle_time, lost = False, False, "", None, None
    final_filtered, final_ratio, test = np.nan, np.nan, None
    zero_twist = np.zeros(6)

    def record(w, s, s_ref, twist, phase_idx, err, dq=None, ratio=0.0):
        rec["t"].append(t); rec["w"].append(w); rec["R"].append(R); rec["tvec"].append(tv)
        rec["twist"].append(twist); rec["s_meas"].append(s); rec["s_ref"].append(s_ref)
        rec["phase"].append(phase_idx); rec["err"].append(err)
        if drive is not None:
            rec["q"].append(drive.q); rec["dq"].append(zero_dq if dq is None else dq)
            rec["sigma"].append(drive.sigma); rec["ratio"].append(ratio)

    done = False
    for p_i, ph in enumerate(phases):
        n_steps = int(round(ph.duration / cfg.dt))
        row_weight = None
        if ph.settle:
            std = goal.std_px if ph.noise_weighted else np.full(m, goal.std_px.max())
            test = settle_test(std, goal.frames, cfg.dt, ph.gain, cfg.tol_px)
            if ph.noise_weighted and np.all(goal.std_px > 0):
                row_weight = 1.0 / goal.std_px
            n = test.window_steps
            # The last window of pixel errors in a ring with its running sum (re-summed
            # exactly at each wrap: no rounding drift); `below` counts steps under the floor.
            ring = np.zeros((n, m))
            total = np.zeros(m)
            filled = head = below = 0
        last = p_i == len(phases) - 1
        phase_idx = PHASES.index(ph.name)
        for step in range(n_steps + (1 if last else 0)):
            w, s_ref, ds_dt = ph.reference(k, t)
            why, s = kernel.observe(R, tv, rng)
            if why is not None:  # record the pose where it happened, with no measurement
                lost = {"time_s": t, "reason": why}
                reason = f"features lost at t = {t:.2f} s: {why}"
                record(w, np.full(m, np.nan), s_ref, zero_twist, phase_idx, np.nan)
                done = True
                break
            e_px = W_star @ (s - s_star)
            err = float(np.abs(e_px).max())  # array methods: no fromnumeric wrapper per step
            if ph.settle:
                total += e_px - ring[head]
                ring[head] = e_px
                head = (head + 1) % n
                filled = min(filled + 1, n)
                if head == 0:
                    total = ring.sum(axis=0)
                if filled == n:
                    mean_px = np.abs(total / n)
                    final_filtered = float(mean_px.max())
                    final_ratio = float((mean_px / test.floor_px).max())
                    below = below + 1 if final_ratio < 1.0 else 0
                    if below >= test.hold_steps:
                        settled, success, settle_time = True, True, t
                        reason = (f"settled at t = {t:.2f} s: mean feature error over "
                                  f"{SETTLE_WINDOW_S:g} s {final_filtered:.3g} px, every feature "
                                  f"below its noise floor ({_floors(test)}) for "
                                  f"{test.hold_steps * cfg.dt:.3g} s")
                        record(w, s, s_ref, zero_twist, phase_idx, err)
                        done = True
                        break
            if last and step == n_steps:  # time is up: record the final state, no command
                record(w, s, s_ref, zero_twist, phase_idx, err)
                break
            try:
                twist = kernel.twist(s, s_ref, ph.centers(k, s, kernel.centers_from_depths),
                                     ph.gain, ds_dt, row_weight)
            except (ValueError, np.linalg.LinAlgError) as exc:
                reason = f"control failed at t = {t:.2f} s: {exc}"
                done = True
                break
            if not np.isfinite(twist).all():
                reason = f"control failed at t = {t:.2f} s: non-finite twist"
                done = True
                break
            if drive is None:
                record(w, s, s_ref, twist, phase_idx, err)
                R, tv = kernel.step(R, tv, twist, cfg.dt)
            else:
                dq, ratio, stop = drive.rates(twist, cfg.dt, t,
                                              ph.joints(k) if ph.joints else None, ph.gain)
                if stop is not None:  # protective stop: the arm stays, the run ends failed
                    reason = stop["message"]
                    record(w, s, s_ref, zero_twist, phase_idx, err, None, ratio)
                    done = True
                    break
                record(w, s, s_ref, twist, phase_idx, err, dq, ratio)
                R, tv = drive.advance(dq, cfg.dt)
            k += 1
            t = k * cfg.dt
        if done:
            break
    if not done:
        reason = (f"did not settle within {phases[-1].duration:g} s: mean feature error "
                  f"{final_filtered:.3g} px, {final_ratio:.3g} x its noise floor ({_floors(test)}, "
                  f"to hold for {test.hold_steps * cfg.dt:.3g} s)")
    options = dict(options, settle=test.to_dict() if test is not None else None)
    arr = {key: np.array(v, dtype=float) for key, v in rec.items()}
    joints = None if drive is None else drive.run(arr["q"], arr["dq"], arr["sigma"],
                                                  arr["ratio"], stop)
    final = Pose(arr["R"][-1], arr["tvec"][-1])
    rot_err, trans_err = pose_error(scenario.desired, final)
    check = check_execution(scenario, arr["t"], list(map(PoseView, arr["R"], arr["tvec"])))
    return Execution(
        kind=kind, success=success, reason=reason, settled=settled,
        t=arr["t"], w=arr["w"], R=arr["R"], tvec=arr["tvec"], twist=arr["twist"],
        s_meas=arr["s_meas"], s_ref=arr["s_ref"], phase=arr["phase"].astype(int),
        feature_error_px=arr["err"],
        final_translation_error=trans_err, final_rotation_error_deg=rot_err,
        final_feature_error_px=final_filtered,
        final_feature_error_px_last=float(arr["err"][-1]),
        initial_distance=float(np.linalg.norm(scenario.initial.t - scenario.desired.t)),
        target_distance=float(np.linalg.norm(tgt.centers.mean(axis=0) - scenario.desired.t)),
        settle_time_s=settle_time, check=check, options=options, lost=lost, joints=joints,
    )


def _planned_joints(plan, ws: np.ndarray, lambda2: float, samples: int = 201):
    """(tracking, regulation) joint references k -> (q_ref, dq_ref/dt) (rad, rad/s) of a plan
    with its own joints (plan.joints, docs/design.md §17) at the tracking steps' w (sampled at
    `samples` evenly spaced w and interpolated: a reference, not a check), and q(1) at rest;
    (None, None) for a free-camera plan."""
    own = getattr(plan, "joints", None)
    grid = np.linspace(0.0, 1.0, samples)
    Qg = own(grid) if callable(own) else None
    if Qg is None:
        return None, None
    Qg = np.asarray(Qg, dtype=float).reshape(samples, -1)
    dQg = np.gradient(Qg, grid, axis=0, edge_order=2)  # dq/dw
    Q = np.column_stack([np.interp(ws, grid, c) for c in Qg.T])
    dQ = np.column_stack([np.interp(ws, grid, c) for c in dQg.T]) * (lambda2 * (1.0 - ws))[:, None]
    rest = np.zeros(Qg.shape[1])
    return (lambda k: (Q[k], dQ[k])), (lambda k: (Qg[-1], rest))


def _through_arm(scenario: Scenario, arm: bool | None) -> bool:
    """Whether a run is executed through the arm: by default when the scenario has one."""
    if arm and scenario.robot is None:
        raise ValueError("arm=True needs a scenario with a robot")
    return scenario.robot is not None if arm is None else bool(arm)


def _rng(rng_or_seed) -> np.random.Generator:
    if isinstance(rng_or_seed, np.random.Generator):
        return rng_or_seed
    return np.random.default_rng(rng_or_seed)


def _as_goal(scenario: Scenario, s_desired) -> GoalImage:
    """A GoalImage as given, or for a bare s* (m,): one image, the model's noise on every row.

    A bare vector does not say how many images it averages, and one is what it usually is
    (Estimate.s_desired, ``desired_features``). Taking it for control.desired_frames images
    set the settling floors ~5x below the offset that one image's noise leaves at rest: the
    180 deg fly-around, at rest 1 deg / 1 % from F* for every seed, settled for 6 of 12."""
    if isinstance(s_desired, GoalImage):
        return s_desired
    s = np.asarray(s_desired, dtype=float)
    return GoalImage(s, np.full(s.size, clipped_normal_std(scenario.camera.noise)), 1)


def _planned_table(ff, ws: np.ndarray):
    """The plan's (s_p, ds_p/dw, centres) at path parameters ws by one mapped evaluation:
    (n, m), (n, m), (n, n_entities, 3); each row equals ff(ws[k])."""
    n = len(ws)
    s, ds, C = ff.map(n)(np.asarray(ws, dtype=float).reshape(1, -1))
    n_ent = C.shape[1] // n
    return (np.array(s).T, np.array(ds).T,
            np.array(C).reshape(3, n, n_ent).transpose(1, 2, 0))


def track_plan(scenario: Scenario, plan, s_desired, rng_or_seed=None, *,
               feedforward: bool | None = None, interaction: str | None = None,
               control: ControlConfig | None = None, fast: bool = True,
               arm: bool | None = None) -> Execution:
    """Follow plan's image trajectory from the true F°, then regulate to s_desired (s*).

    plan: a successful planner.Plan; s_desired: the goal, a GoalImage (``desired_image``) or
    (m,) measured desired features (normalized, K_estimated) of one image, e.g.
    Estimate.s_desired (an average of several: pass its GoalImage). feedforward / interaction override
    scenario.control; control replaces it. fast: per-step numbers by the numpy twins of
    ``vsplan.fastpath`` (default; ~20-50x faster) or, False, by the library's CasADi formulas
    (the reference the twins are tested against). arm: execute through scenario.robot
    (default: when the scenario has one). Returns the recorded, checked Execution.
    """
    cfg = control or scenario.control
    if feedforward is not None or interaction is not None:
        cfg = replace(cfg, **{k: v for k, v in (("feedforward", feedforward),
                                               ("interaction", interaction)) if v is not None})
    if cfg.interaction not in INTERACTIONS:
        raise ValueError(f"control.interaction must be one of {INTERACTIONS}, got {cfg.interaction!r}")
    if not (cfg.dt > 0 and cfg.duration >= 0 and cfg.regulation_time > 0):
        raise ValueError("control: need dt > 0, duration >= 0 and regulation_time > 0")
    goal = _as_goal(scenario, s_desired)
    s_star = goal.s
    tgt = scenario.target
    l1, l2 = cfg.lambda1, cfg.lambda2
    # The reference of every tracking step (k = 0 .. n_track) and the plan's end, by one
    # mapped evaluation of w -> (s_p, ds_p/dw, centres) instead of one call per step.
    n_track = int(round(cfg.duration / cfg.dt))
    times = np.arange(n_track + 1) * cfg.dt
    ws = path_parameter(times, l2)
    S_p, DS_dw, C_p = _planned_table(plan.feature_functions, np.append(ws, 1.0))
    DS_dt = (l2 * np.exp(-l2 * times))[:, None] * DS_dw[:-1] if cfg.feedforward else None
    C_end = C_p[-1]

    def track_ref(k, t):
        return float(ws[k]), S_p[k], (DS_dt[k] if DS_dt is not None else None)

    def track_centers(k, s, from_depths):
        C = C_p[k]
        return C if cfg.interaction == "planned" else from_depths(s, C[:, 2])

    # In regulation the reference is s*, not s_p(1): with "planned", L at s* and the planned
    # end depths; with "current", at the measured features and the planned end depths.
    C_star = centers_from_depths(tgt, s_star, C_end[:, 2])

    def regulate_centers(k, s, from_depths):
        return C_star if cfg.interaction == "planned" else from_depths(s, C_end[:, 2])

    through_arm = _through_arm(scenario, arm)
    track_q, end_q = _planned_joints(plan, ws, l2) if through_arm else (None, None)
    phases = [
        _Phase("track", cfg.duration, track_ref, track_centers, False, l1, joints=track_q),
        _Phase("regulate", cfg.regulation_time, lambda k, t: (1.0, s_star, None), regulate_centers,
               True, cfg.regulation_gain, noise_weighted=True, joints=end_q),
    ]
    options = {"lambda1": l1, "lambda2": l2, "dt": cfg.dt, "duration": cfg.duration,
               "regulation_time": cfg.regulation_time, "regulation_gain": cfg.regulation_gain,
               "tol_px": cfg.tol_px, "desired_frames": cfg.desired_frames,
               "feedforward": cfg.feedforward, "interaction": cfg.interaction,
               "regulation_noise_weighted": True,
               "settle_window_s": SETTLE_WINDOW_S,
               "measurement": scenario.estimation.measurement,
               "planned_joints_in_null_space": track_q is not None}
    return _simulate(scenario, phases, goal, _rng(rng_or_seed), cfg, "tracking", options, fast,
                     through_arm)


def plain_ibvs(scenario: Scenario, s_desired, desired_depths, rng_or_seed=None, *,
               control: ControlConfig | None = None, fast: bool = True,
               noise_weighted: bool = False, arm: bool | None = None) -> Execution:
    """The baseline: IBVS from the true F° straight to s_desired, no plan (same gains).

    desired_depths: (n,) depth z0* of each entity at the (estimated) desired pose, length;
    L^ is at the current measured features with these depths. Time budget duration +
    regulation_time, the same settling test as the tracking. fast: as in track_plan.
    noise_weighted: the law in units of the goal's noise, as the tracking's final regulation
    (default: the textbook law, a least-squares fit in pixels). arm: as in track_plan.
    """
    cfg = control or scenario.control
    goal = _as_goal(scenario, s_desired)
    s_star = goal.s
    tgt = scenario.target
    depths = np.asarray(desired_depths, dtype=float).reshape(-1)
    if depths.shape != (len(tgt.entities),) or not np.all(depths > 0):
        raise ValueError(f"desired_depths must be {len(tgt.entities)} positive depths, got {depths}")
    phases = [_Phase("ibvs", cfg.duration + cfg.regulation_time, lambda k, t: (np.nan, s_star, None),
                     lambda k, s, from_depths: from_depths(s, depths), True, cfg.lambda1,
                     noise_weighted)]
    options = {"lambda1": cfg.lambda1, "dt": cfg.dt,
               "time_budget": cfg.duration + cfg.regulation_time, "tol_px": cfg.tol_px,
               "interaction": "current measured features, desired depths",
               "noise_weighted": noise_weighted,
               "settle_window_s": SETTLE_WINDOW_S,
               "measurement": scenario.estimation.measurement}
    return _simulate(scenario, phases, goal, _rng(rng_or_seed), cfg, "baseline", options, fast,
                     _through_arm(scenario, arm))
