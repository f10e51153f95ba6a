"""Relative pose of F* in F° by virtual visual servoing on the target model (paper §3.1).

Each image is fitted alone: a virtual camera (pose in the target's world frame) is servoed by
damped Gauss-Newton steps in pixel units until the model features of ``target.features_at``
match the measured ones (eq 7); a step is kept only if it lowers the residual. Pose updates
(``method``): ``se3`` (exact SE(3) exponential, default), ``rotvec`` (eqs 10-13 with the
corrected rate matrix) and ``rotvec_printed`` (the printed one, kept as evidence); the maths
is docs/math.md §5. Each view is fitted from several starts (the nominal pose, closed-form
poses from the spheres, orbits for targets without spheres); the converged fit of least
residual wins, and a second pose fitting nearly as well makes the view ambiguous.

``estimate_relative_pose`` returns an ``Estimate``: F° and F* in the world frame and
``relative`` = F* in F° (R, t as in docs/design.md §3), residuals in px, conditioning and
errors against the true poses. Design and measurements: docs/design.md §8.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from . import features
from .geometry import (
    Pose,
    integrate_twist,
    matrix_from_rotvec,
    pose_error,
    relative,
    rotvec_from_matrix,
    camera_from_parent,
    skew,
)
from .imaging import (features_from_pixels, measure_scenario_pixels, pixel_error_matrix,
                      pixel_noise_covariance)
from .intrinsics import MIN_INFORMATION_SV, NAMES, condition, fit_joint
from .scenario import EstimationConfig, Noise, Scenario
from .target import Target

METHODS = ("se3", "rotvec", "rotvec_printed")
DETECTION_STD_PX = 0.25  # assumed subpixel error of centroids detected in noise-free images
_MAX_DAMPING_TRIES = 40  # per step; > the 21 a finite mu_max needs (fit_view)


# --- rotation-vector update (docs/math.md §5) -------------------------------------------------------

def rotvec_rate_matrix(r, printed: bool = False) -> np.ndarray:
    """M with r_dot = M(r) w for a camera-frame angular velocity w (docs/math.md §5, eq 13).

    Corrected: M = J_r^-1(r) = I + [r]x/2 + (1/rho^2)(1 - (rho/2) cot(rho/2)) [r]x^2.
    printed=True: the paper's M, whose [delta]x^2 coefficient is about twice too large.
    M = I at r = 0; singular at |r| = 2 pi.
    """
    r = np.asarray(r, dtype=float).reshape(3)
    rho = float(np.linalg.norm(r))
    if rho < 1e-8:
        return np.eye(3)
    S = skew(r)
    if printed:
        D = skew(-r / rho)  # [delta]x with delta = -r/|r|
        h = rho / 2.0
        return np.eye(3) - h * D + (h**2 / np.sin(h) ** 2) * (1.0 - np.sin(rho) / rho) * (D @ D)
    if rho < 1e-4:
        c = 1.0 / 12.0 + rho**2 / 720.0  # series of (1 - (rho/2) cot(rho/2)) / rho^2
    else:
        c = (1.0 - (rho / 2.0) / np.tan(rho / 2.0)) / rho**2
    return np.eye(3) + 0.5 * S + c * (S @ S)


def _update(pose: Pose, xi: np.ndarray, method: str) -> Pose:
    """Pose after the virtual camera moves by the twist xi (dt = 1)."""
    if method == "se3":
        return integrate_twist(pose, xi, 1.0)
    r = rotvec_from_matrix(pose.R)
    r = r + rotvec_rate_matrix(r, printed=(method == "rotvec_printed")) @ xi[3:]
    R = matrix_from_rotvec(r)  # wrapping: R is what is stored, r = log R is taken afresh
    return Pose(R, pose.t + pose.R @ xi[:3])


# --- closed-form start -------------------------------------------------------------------------

def sphere_center_from_feature(feature, radius: float) -> np.ndarray:
    """Camera-frame centre (3,) of a sphere of known radius from its [xc, yc, s3] (normalized).

    Inverts s = sphere_feature(c, r) (docs/math.md §1): with x0 = xc D / z0, y0 = yc D / z0 and
    u = z0^2, 2 s3 / r^2 = rho^2 / u + 2 / (u - r^2), rho^2 = xc^2 + yc^2, i.e.
    (2 s3 / r^2) u^2 - (2 s3 + rho^2 + 2) u + rho^2 r^2 = 0, whose larger root is the only one
    with u > r^2 (the quadratic is -2 r^2 < 0 at u = r^2).
    """
    xc, yc, s3 = (float(v) for v in np.asarray(feature, dtype=float).reshape(3))
    r = float(radius)
    if not s3 > 0 or not r > 0:
        raise ValueError(f"need s3 > 0 and radius > 0, got s3 = {s3}, radius = {r}")
    rho2 = xc * xc + yc * yc
    a, b, c = 2.0 * s3 / r**2, -(2.0 * s3 + rho2 + 2.0), rho2 * r**2
    u = (-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    z0 = np.sqrt(u)
    D = u - r**2
    return np.array([xc * D / z0, yc * D / z0, z0])


def rigid_from_correspondences(cam, world) -> Pose:
    """Pose (R, t) minimising sum |R cam_i + t - world_i|^2 (Kabsch/Horn), (n, 3) each, n >= 3."""
    cam, world = np.asarray(cam, dtype=float), np.asarray(world, dtype=float)
    cc, cw = cam.mean(axis=0), world.mean(axis=0)
    H = (cam - cc).T @ (world - cw)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return Pose(R, cw - R @ cc)


def _point_depths(ray, anchor, dist) -> list[float]:
    """Depths z > 0 with |z ray - anchor| = dist for ray = (x, y, 1) (camera frame)."""
    a, b, c = ray @ ray, -2.0 * ray @ anchor, anchor @ anchor - dist**2
    disc = b * b - 4.0 * a * c
    disc = max(disc, 0.0)  # noise can make the ray miss the circle: take the closest depth
    roots = {(-b + np.sqrt(disc)) / (2.0 * a), (-b - np.sqrt(disc)) / (2.0 * a)}
    return [z for z in roots if z > 0]


def closed_form_candidates(target: Target, s) -> list[Pose]:
    """Candidate camera poses (world) from measured features s, with >= 1 sphere.

    Spheres give camera-frame centres directly; points are placed on their rays at their known
    distance from the first sphere centre (both roots). Empty when there are fewer than three
    usable correspondences (a single sphere and no points, or collinear ones).
    """
    s = np.asarray(s, dtype=float)
    slices = target.feature_slices()
    ns = len(target.spheres)
    if ns == 0:
        return []
    centers = [sphere_center_from_feature(s[sl], e.radius)
               for e, sl in zip(target.spheres, slices[:ns])]
    world = target.centers
    options = []
    for e, sl in zip(target.points, slices[ns:][:4]):  # at most 2^4 combinations
        ray = np.array([s[sl][0], s[sl][1], 1.0])
        dist = float(np.linalg.norm(e.center - target.spheres[0].center))
        options.append([z * ray for z in _point_depths(ray, centers[0], dist)])
    npts = len(options)
    poses = []
    for combo in itertools.product(*options):
        cam = np.array(centers + list(combo))
        wld = world[: ns + npts]
        if len(cam) < 3 or np.linalg.matrix_rank(cam - cam.mean(axis=0), tol=1e-9) < 2:
            continue
        poses.append(rigid_from_correspondences(cam, wld))
    return poses


def orbit_candidates(target: Target, around: Pose) -> list[Pose]:
    """Starts for targets without a closed form: around rotated about the target centroid.

    By 45 and 90 deg about the camera's x and y axes (both signs), and by 90, 180 and 270 deg
    about the line from the camera centre to the centroid (11 poses, world frame).
    """
    ctr = target.centers.mean(axis=0)
    view = ctr - around.t
    view = view / np.linalg.norm(view)
    turns = [(a * sgn * around.R[:, k]) for k in (0, 1) for sgn in (1, -1)
             for a in (np.pi / 4, np.pi / 2)]
    turns += [a * view for a in (np.pi / 2, np.pi, 1.5 * np.pi)]
    out = []
    for rv in turns:
        Q = matrix_from_rotvec(rv)
        out.append(Pose(Q @ around.R, ctr + Q @ (around.t - ctr)))
    return out


def nominal_pose(target: Target) -> Pose:
    """A start when no pose is known: world axes, 3 target spans behind the target centroid."""
    C = target.centers
    span = max(float(np.ptp(C, axis=0).max()), 4.0 * float(target.radii.max()), 1e-9)
    return Pose(np.eye(3), C.mean(axis=0) - np.array([0.0, 0.0, 3.0 * span]))


# --- one view ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class ViewFit:
    """Result of fitting one image: the camera pose in the world frame and how it was found."""

    pose: Pose
    converged: bool
    iterations: int
    residual_px: float  # max |W (s(pose) - s_meas)|, pixels
    rms_px: float
    reason: str
    start: str  # which start led to this fit
    history_px: tuple = ()  # max residual (px) after each kept step, start first
    alternatives: tuple = ()  # other local minima that fit: dicts residual_px, rotation_deg, ...
    rot_deg_per_px: float = float("nan")  # predicted 1-sigma rotation error per px of noise
    trans_per_px: float = float("nan")  # the same for the camera centre (length units per px)

    def to_dict(self) -> dict:
        return {
            "converged": self.converged,
            "iterations": self.iterations,
            "residual_px": self.residual_px,
            "rms_px": self.rms_px,
            "reason": self.reason,
            "start": self.start,
            "alternatives": [dict(a) for a in self.alternatives],
            "rot_deg_per_px": self.rot_deg_per_px,
            "trans_per_px": self.trans_per_px,
            "R": self.pose.R.tolist(),
            "t": self.pose.t.tolist(),
        }


@lru_cache(maxsize=64)
def _stacked_function(kinds_radii: tuple) -> ca.Function:
    """One casadi.Function C (n x 3 camera-frame centres) -> (s, L) for ((class, radius), ...).

    The per-entity formulas are vsplan.features' (through each entity's feature_expr and
    features.interaction_expr); stacking them in one Function replaces 2n calls per
    iteration by one.
    """
    C = ca.SX.sym("C", len(kinds_radii), 3)
    rows_s, rows_L = [], []
    for i, (cls, r) in enumerate(kinds_radii):
        c = C[i, :].T
        rows_s.append(cls.feature_expr(c, r))
        rows_L.append(features.interaction_expr(cls.feature_expr, c, r))
    return ca.Function("stacked", [C], [ca.vertcat(*rows_s), ca.vertcat(*rows_L)])


def _model(target: Target, pose: Pose):
    """Model features s (m,) and interaction matrix L (m, 6) at a world pose, or None if an
    entity is not in front of the camera."""
    C = camera_from_parent(pose, target.centers)
    if not np.all(C[:, 2] > target.radii):
        return None
    f = _stacked_function(tuple((type(e), float(e.radius)) for e in target.entities))
    s, L = f(C)
    return np.array(s).reshape(-1), np.array(L)


def _residual(target, W, s_meas, pose):
    """Pixel residual and its Jacobian W L at a pose, or None if an entity is behind."""
    m = _model(target, pose)
    if m is None:
        return None
    return W @ (m[0] - s_meas), W @ m[1]


def fit_view(
    target: Target,
    s_meas,
    K_estimated,
    start: Pose,
    config: EstimationConfig = EstimationConfig(),
    method: str | None = None,
    accept_px: float = 3.0,
    start_label: str = "given",
) -> ViewFit:
    """Servo a virtual camera from start (world pose) until its features match s_meas.

    s_meas: stacked measured features (normalized with K_estimated). Units of the result:
    pose in the world frame and scenario units; residuals in pixels of K_estimated.
    """
    method = config.method if method is None else method
    if method not in METHODS:
        raise ValueError(f"estimation method must be one of {METHODS}, got {method!r}")
    s_meas = np.asarray(s_meas, dtype=float)
    if s_meas.shape != (target.feature_size,):
        raise ValueError(
            f"measured features have shape {s_meas.shape}, the target needs ({target.feature_size},)"
        )
    W = pixel_error_matrix(target, K_estimated, s_meas)
    pose = start
    out = _residual(target, W, s_meas, pose)
    if out is None:
        return ViewFit(start, False, 0, float("inf"), float("inf"),
                       "start pose does not see every entity in front of the camera", start_label)
    e, J = out
    cost = float(e @ e)
    if not np.isfinite(cost):
        return ViewFit(start, False, 0, float("inf"), float("inf"),
                       "non-finite feature residual at the start pose", start_label)
    history, costs = [float(np.max(np.abs(e)))], [cost]
    mu, n, status = config.damping, 0, ""
    while True:
        if np.max(np.abs(e)) < config.tol_px:
            status = "tolerance"
            break
        if n >= config.max_iter:
            status = "iteration limit"
            break
        JtJ, g = J.T @ J, J.T @ e
        mu_max = 1e8 * max(float(np.max(np.diag(JtJ))), 1e-300)
        if not (np.isfinite(mu_max) and np.all(np.isfinite(g))):
            status = "non-finite Jacobian (the pose is degenerate for the image model)"
            break
        kept = False
        # mu grows tenfold from at least 1e-12 mu_max: at most 21 tries reach mu_max.
        for _ in range(_MAX_DAMPING_TRIES):
            if not mu <= mu_max:
                break
            try:
                xi = -config.gain * np.linalg.solve(JtJ + mu * np.eye(6), g)
                cand = _update(pose, xi, method)
            except (ValueError, np.linalg.LinAlgError):  # non-finite step: damp more
                mu = max(10.0 * mu, 1e-12 * mu_max)
                continue
            out = _residual(target, W, s_meas, cand)
            if out is not None and float(out[0] @ out[0]) < cost:
                kept = True
                break
            mu = max(10.0 * mu, 1e-12 * mu_max)  # also when damping = 0
        if not kept:
            status = "stationary (no step lowers the residual)"
            break
        e_new, J = out
        new_cost = float(e_new @ e_new)
        decrease = (cost - new_cost) / cost
        pose, e, cost, n = cand, e_new, new_cost, n + 1
        mu = max(mu / 10.0, config.damping)
        history.append(float(np.max(np.abs(e))))
        costs.append(cost)
        if decrease < 1e-12 and history[-1] >= config.tol_px:
            status = "stationary (residual no longer decreasing)"
            break
        if n >= 20 and history[-1] > accept_px and costs[-1] > 0.99 * costs[-21]:
            status = "stagnating (|e|^2 fell < 1 % in 20 steps)"
            break
    res = float(np.max(np.abs(e)))
    rms = float(np.sqrt(np.mean(e**2)))
    if res < config.tol_px:
        converged, reason = True, "tolerance reached"
    elif status == "iteration limit":
        converged, reason = False, f"iteration limit {config.max_iter} reached, residual {res:.3g} px"
    elif res <= accept_px:
        converged, reason = True, f"least-squares minimum, residual {res:.3g} px <= {accept_px:g} px"
    else:
        converged, reason = False, f"local minimum: {status}, residual {res:.3g} px > {accept_px:g} px"
    rot_px, trans_px = _sensitivity(J)
    return ViewFit(pose, converged, n, res, rms, reason, start_label, tuple(history),
                   rot_deg_per_px=rot_px, trans_per_px=trans_px)


def _sensitivity(J: np.ndarray) -> tuple[float, float]:
    """Worst-direction pose error per pixel of feature noise: (deg/px, length/px).

    With independent noise of std sigma (px) on every feature, the least-squares pose has
    covariance sigma^2 (J^T J)^-1 (twist coordinates); these are the square roots of the
    largest eigenvalues of its rotation and translation blocks for sigma = 1 px.
    """
    try:
        C = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return float("inf"), float("inf")
    rot = np.sqrt(max(np.linalg.eigvalsh(C[3:, 3:]).max(), 0.0))
    trans = np.sqrt(max(np.linalg.eigvalsh(C[:3, :3]).max(), 0.0))
    return float(np.degrees(rot)), float(trans)


def _same_pose(a: Pose, b: Pose, length: float) -> bool:
    rot, trans = pose_error(a, b)
    return rot < 0.5 and trans < 0.01 * length


def fit_view_robust(
    target: Target,
    s_meas,
    K_estimated,
    start: Pose,
    config: EstimationConfig = EstimationConfig(),
    method: str | None = None,
    accept_px: float = 3.0,
    start_label: str = "given",
    restart: bool = True,
    ambiguity_px: float = 0.0,
) -> ViewFit:
    """fit_view from start and (restart=True) from every closed-form candidate; keep the best.

    Without a closed form (no sphere), the extra starts are ``orbit_candidates`` of start.

    The best fit is the converged one of least residual. The other converged fits that reach a
    distinct pose (>= 0.5 deg or >= 1 % of the target distance away) are listed in
    ``alternatives``. If one of them fits within ambiguity_px of the best residual, the images
    do not tell the poses apart and the fit is reported as not converged ("ambiguous").
    """
    fits = [fit_view(target, s_meas, K_estimated, start, config, method, accept_px, start_label)]
    if restart:
        starts = [(f"closed form #{i}", p) for i, p in enumerate(closed_form_candidates(target, s_meas))]
        if not starts:
            starts = [(f"orbit start #{i}", p) for i, p in enumerate(orbit_candidates(target, start))]
        for label, cand in starts:
            fits.append(fit_view(target, s_meas, K_estimated, cand, config, method, accept_px, label))
    best = min(fits, key=lambda f: (not f.converged, f.residual_px))
    length = float(np.linalg.norm(target.centers.mean(axis=0) - best.pose.t))
    if fits[0].converged and _same_pose(fits[0].pose, best.pose, length):
        best = fits[0]  # the same minimum: keep the paper's path and its iteration count
    elif best is not fits[0]:
        best = replace(best, start=f"{best.start} (from {start_label}: {fits[0].reason})")
    alternatives = []
    for f in sorted(fits, key=lambda f: f.residual_px):
        if not f.converged or _same_pose(f.pose, best.pose, length):
            continue
        if any(_same_pose(f.pose, a.pose, length) for a in alternatives):
            continue
        alternatives.append(f)
    alt = tuple(
        {"residual_px": f.residual_px, "rotation_deg": pose_error(f.pose, best.pose)[0],
         "translation": pose_error(f.pose, best.pose)[1]}
        for f in alternatives
    )
    best = replace(best, alternatives=alt)
    if best.converged and alt and alt[0]["residual_px"] <= best.residual_px + ambiguity_px:
        a = alt[0]
        best = replace(best, converged=False, reason=(
            f"ambiguous: a pose {a['rotation_deg']:.3g} deg / {a['translation']:.3g} away fits "
            f"{a['residual_px']:.3g} px, within {ambiguity_px:g} px of {best.residual_px:.3g} px"))
    return best


# --- both views --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Estimate:
    """Estimated F° and F* (world frame), the relative pose of F* in F°, and the errors."""

    initial: Pose  # estimated F° in the world (target-model) frame
    desired: Pose  # estimated F* in the world frame
    relative: Pose  # estimated F* in F° = relative(initial, desired)
    converged: bool
    reason: str
    residual_px: float  # worst of the two views
    iterations: dict  # {"desired": n, "initial": n}
    rotation_error_deg: float  # of `relative` against the true relative pose
    translation_error: float  # scenario length units
    fit_initial: ViewFit
    fit_desired: ViewFit
    method: str
    measurement: str
    s_initial: np.ndarray = field(repr=False)  # measured features at F° (normalized with K)
    s_desired: np.ndarray = field(repr=False)
    K: np.ndarray | None = field(default=None, repr=False)  # intrinsics used downstream
    intrinsics: dict = field(default_factory=dict)  # "refine" report (empty for fixed)

    def is_success(self) -> bool:
        return self.converged

    def summary(self, units: str = "") -> str:
        """Human-readable report: status, both views, F* in F°, errors (degrees, units)."""
        u = f" {units}" if units else ""
        rv = np.degrees(rotvec_from_matrix(self.relative.R))
        lines = [
            f"estimate of F* in F° ({self.method} update, {self.measurement} measurement): "
            + ("converged" if self.converged else "NOT converged") + f" ({self.reason})",
        ]
        for name, f in (("F*", self.fit_desired), ("F°", self.fit_initial)):
            lines.append(
                f"  {name}: {f.iterations} iterations, residual {f.residual_px:.3g} px "
                f"(rms {f.rms_px:.3g}), {f.reason}; start: {f.start}")
            for a in f.alternatives:
                lines.append(
                    f"      other minimum: {a['rotation_deg']:.3g} deg / {a['translation']:.3g}{u} "
                    f"away, residual {a['residual_px']:.3g} px")
            lines.append(
                f"      sensitivity: {f.rot_deg_per_px:.3g} deg/px, {f.trans_per_px:.3g}{u}/px "
                "(worst direction, per px of feature noise)")
        if self.intrinsics:
            lines.append("  intrinsics: " + intrinsics_line(self.intrinsics))
        lines += [
            f"  R: rotvec [{rv[0]:.4f}, {rv[1]:.4f}, {rv[2]:.4f}] deg (angle {np.linalg.norm(rv):.4f} deg)",
            "  t: [" + ", ".join(f"{x:.4f}" for x in self.relative.t) + f"]{u}",
            f"  error vs truth: rotation {self.rotation_error_deg:.4g} deg, "
            f"translation {self.translation_error:.4g}{u}",
        ]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """The 'estimation' section of result.json (docs/design.md §5): R, t = F* in F°."""
        return {
            "converged": self.converged,
            "reason": self.reason,
            "iterations": dict(self.iterations),
            "residual_px": self.residual_px,
            "rotation_error_deg": self.rotation_error_deg,
            "translation_error": self.translation_error,
            "R": self.relative.R.tolist(),
            "t": self.relative.t.tolist(),
            "method": self.method,
            "measurement": self.measurement,
            "views": {"desired": self.fit_desired.to_dict(), "initial": self.fit_initial.to_dict()},
            "K": None if self.K is None else np.asarray(self.K).tolist(),
            "intrinsics": dict(self.intrinsics) if self.intrinsics else {"mode": "fixed"},
            "measured": {"initial": self.s_initial.tolist(), "desired": self.s_desired.tolist()},
        }


def estimate_relative_pose(
    scenario: Scenario,
    rng_or_seed: np.random.Generator | int | None = None,
    *,
    method: str | None = None,
    measurement: str | None = None,
    accept_px: float | None = None,
    ambiguity_px: float | None = None,
    restart: bool = True,
    intrinsics: str | None = None,
) -> Estimate:
    """Simulate both images and estimate the pose of F* in F° by virtual visual servoing.

    rng_or_seed: a Generator, a seed, or None for scenario.seed; s° is drawn first, then s*.
    method / measurement / intrinsics default to scenario.estimation. accept_px: the largest
    stationary residual (px) accepted as converged; default 3 clip_px + 2 px (noise plus
    calibration floor). ambiguity_px: a distinct pose fitting within this of the best residual
    makes the view ambiguous (not converged); default 2 std_px. restart: also fit from the
    closed-form starts.
    """
    cfg = scenario.estimation
    measurement = cfg.measurement if measurement is None else measurement
    if isinstance(rng_or_seed, np.random.Generator):
        rng = rng_or_seed
    else:
        rng = np.random.default_rng(scenario.seed if rng_or_seed is None else rng_or_seed)
    px_init = measure_scenario_pixels(scenario, scenario.initial, rng, measurement)
    px_des = measure_scenario_pixels(scenario, scenario.desired, rng, measurement)
    est = estimate_from_pixels(scenario, px_init, px_des, method=method, measurement=measurement,
                               accept_px=accept_px, ambiguity_px=ambiguity_px, restart=restart,
                               intrinsics=intrinsics)
    if not np.isfinite(est.residual_px):  # nothing was fitted (_unusable): no pose to compare
        return est
    rot_err, trans_err = pose_error(relative(scenario.initial, scenario.desired), est.relative)
    info = est.intrinsics
    if info.get("refined"):  # in simulation: the refined K against the true one
        K = scenario.camera.K
        info = {**info, "error_vs_true": _k_errors(est.K, K),
                "K_estimated_error_vs_true": _k_errors(scenario.camera.K_estimated, K)}
    return replace(est, rotation_error_deg=rot_err, translation_error=trans_err, intrinsics=info)


def _k_errors(K, K_true) -> dict:
    """{fx, fy, cx, cy: K - K_true (px)}."""
    k, kt = np.asarray(K, float), np.asarray(K_true, float)
    return {n: float(k[i, j] - kt[i, j]) for n, (i, j) in zip(NAMES, ((0, 0), (1, 1), (0, 2), (1, 2)))}


def estimate_from_pixels(
    scenario: Scenario,
    px_initial,
    px_desired,
    *,
    method: str | None = None,
    measurement: str | None = None,
    accept_px: float | None = None,
    ambiguity_px: float | None = None,
    restart: bool = True,
    intrinsics: str | None = None,
    covariances: tuple | None = None,
) -> Estimate:
    """Estimate F° and F* from one pixel measurement per view (``imaging.measure_pixels`` layout).

    The scenario gives the target, K_estimated, the noise (its model weighs the residuals of
    ``refine`` unless covariances = (cov at F°, cov at F*) is given) and the settings. Errors
    against the truth are left NaN (estimate_relative_pose fills them in simulation).
    """
    cfg = scenario.estimation
    method = cfg.method if method is None else method
    measurement = cfg.measurement if measurement is None else measurement
    mode = cfg.intrinsics if intrinsics is None else intrinsics
    if mode not in ("fixed", "refine"):
        raise ValueError(f"estimation intrinsics must be 'fixed' or 'refine', got {mode!r}")
    if accept_px is None:
        accept_px = 3.0 * scenario.camera.noise.clip_px + 2.0
    if ambiguity_px is None:
        ambiguity_px = 2.0 * scenario.camera.noise.std_px
    target, K_est = scenario.target, scenario.camera.K_estimated
    px_init, px_des = np.asarray(px_initial, float), np.asarray(px_desired, float)
    s_init = features_from_pixels(target, K_est, px_init)
    s_des = features_from_pixels(target, K_est, px_des)

    start = scenario.desired if scenario.desired is not None else nominal_pose(target)
    unusable = {name: _unusable(target, sm, scenario.camera.noise)
                for name, sm in (("F*", s_des), ("F°", s_init))}
    if any(unusable.values()):  # no pose explains such an image: nothing to fit
        fit_d, fit_i = (ViewFit(start, False, 0, float("inf"), float("inf"),
                                unusable[n] or "not fitted (the other view is unusable)", "none")
                        for n in ("F*", "F°"))
        return Estimate(
            initial=start, desired=start, relative=relative(start, start), converged=False,
            reason="; ".join(f"{n}: {m}" for n, m in unusable.items() if m),
            residual_px=float("inf"), iterations={"desired": 0, "initial": 0},
            rotation_error_deg=float("nan"), translation_error=float("nan"), fit_initial=fit_i,
            fit_desired=fit_d, method=method, measurement=measurement, s_initial=s_init,
            s_desired=s_des, K=np.array(K_est, dtype=float),
            intrinsics={} if mode == "fixed" else {
                "mode": "refine", "refined": False, "reason": "kept K_estimated: nothing fitted"})
    fit_d = fit_view_robust(target, s_des, K_est, start, cfg, method, accept_px,
                            "nominal desired pose", restart, ambiguity_px)
    fit_i = fit_view_robust(target, s_init, K_est, fit_d.pose, cfg, method, accept_px,
                            "desired estimate", restart, ambiguity_px)
    bad = [f"{name}: {f.reason}" for name, f in (("F*", fit_d), ("F°", fit_i)) if not f.converged]
    est = Estimate(
        initial=fit_i.pose,
        desired=fit_d.pose,
        relative=relative(fit_i.pose, fit_d.pose),
        converged=not bad,
        reason="; ".join(bad) if bad else "both views converged",
        residual_px=max(fit_d.residual_px, fit_i.residual_px),
        iterations={"desired": fit_d.iterations, "initial": fit_i.iterations},
        rotation_error_deg=float("nan"),
        translation_error=float("nan"),
        fit_initial=fit_i,
        fit_desired=fit_d,
        method=method,
        measurement=measurement,
        s_initial=s_init,
        s_desired=s_des,
        K=np.array(K_est, dtype=float),
    )
    if mode == "fixed":
        return est
    if covariances is None:
        covariances = tuple(_weights_covariance(scenario, p, measurement) for p in (px_init, px_des))
    return _refined(scenario, est, ((px_init, covariances[0]), (px_des, covariances[1])),
                    accept_px)


def _unusable(target: Target, s, noise: Noise) -> str:
    """Why measured features s (normalized) fit no pose ('' if they can): a sphere whose
    measured outline has no positive size s3 (a noisy outline folded over itself)."""
    for i, sl in enumerate(target.feature_slices()[: len(target.spheres)]):
        s3 = float(np.asarray(s[sl])[2])
        if not s3 > 0:
            cause = (f": the image noise (camera.noise.std_px = {noise.std_px:g} px) is too "
                     "large for this sphere's image" if noise.std_px > 0 else "")
            return f"target.spheres[{i}]: the measured outline is no ellipse (size s3 = {s3:.3g} <= 0){cause}"
    if not np.all(np.isfinite(s)):
        return "the measured features are not finite"
    return ""


def _weights_covariance(scenario: Scenario, px, measurement: str) -> np.ndarray:
    """Noise covariance of a pixel measurement (the weights of the joint fit).

    Exact analytic images (std_px = 0) are weighted as if their noise were 1e-3 px: the data
    then outweigh the prior on K, as exact data should. Rendered or detected features carry
    the pixel grid's error (the rendered model) and, when the scenario states no noise, a
    detector's subpixel error of DETECTION_STD_PX.
    """
    noise = scenario.camera.noise
    analytic = measurement == "analytic"
    if not noise.std_px > 0:
        noise = Noise(std_px=1e-3 if analytic else DETECTION_STD_PX, clip_px=1.0)
    return pixel_noise_covariance(scenario.target, px, noise,
                                  "analytic" if analytic else "rendered")


def _refined(scenario: Scenario, est: Estimate, views, accept_px: float) -> Estimate:
    """est with both poses and K from the joint fit, or est (K fixed) and the reason why not."""
    cfg, target = scenario.estimation, scenario.target
    report = {"mode": "refine", "prior_pct": cfg.intrinsics_prior_pct,
              "min_singular_value": MIN_INFORMATION_SV}
    ambiguous = [f"{n}: {f.reason}" for n, f in (("F*", est.fit_desired), ("F°", est.fit_initial))
                 if f.reason.startswith("ambiguous")]
    try:
        fit = fit_joint(target, views, scenario.camera.K_estimated, est.initial, est.desired,
                        cfg.intrinsics_prior_pct, cfg.max_iter, accept_px)
    except ValueError as exc:
        return replace(est, intrinsics={**report, "refined": False,
                                        "reason": f"kept K_estimated: {exc}"})
    report.update(fit.to_dict())
    sv = fit.singular_values
    if not fit.observable:
        why = (f"kept K_estimated: not observable (the data's information about fx, fy, cx, cy "
               f"has singular value {sv.min():.3g} < {MIN_INFORMATION_SV:g} prior stds^-1; "
               f"data-only std " + ", ".join(f"{n} {v:.3g}" for n, v in zip(NAMES, fit.data_std))
               + " px)")
        return replace(est, intrinsics={**report, "refined": False, "reason": why})
    if not fit.converged:
        return replace(est, intrinsics={**report, "refined": False,
                                        "reason": f"kept K_estimated: joint fit {fit.reason}"})
    K = fit.K
    report.update(refined=True, reason=(
        f"refined: std " + ", ".join(f"{n} {v:.3g}" for n, v in zip(NAMES, fit.std))
        + f" px, condition {condition(sv):.3g}"))
    joint = "; pose replaced by the joint fit of both views and K"
    return replace(
        est, initial=fit.initial, desired=fit.desired, relative=relative(fit.initial, fit.desired),
        fit_initial=replace(est.fit_initial, pose=fit.initial, reason=est.fit_initial.reason + joint),
        fit_desired=replace(est.fit_desired, pose=fit.desired, reason=est.fit_desired.reason + joint),
        converged=not ambiguous,
        reason="; ".join(ambiguous) if ambiguous else f"joint fit: {fit.reason}",
        residual_px=fit.residual_px,
        s_initial=features_from_pixels(target, K, views[0][0]),
        s_desired=features_from_pixels(target, K, views[1][0]),
        K=K, intrinsics=report)


def intrinsics_line(report: dict) -> str:
    """One line on the intrinsics of an estimate ('refine' report of Estimate.intrinsics)."""
    if not report or report.get("mode") == "fixed":
        return "fixed (K_estimated)"
    line = report.get("reason", "refine")
    err = report.get("error_vs_true")
    if err:
        line += "; error vs true K " + ", ".join(f"{n} {v:+.3g}" for n, v in err.items()) + " px"
    return line
