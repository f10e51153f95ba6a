"""Bounds on every size, count and amount of work a scenario may ask for (docs/scenario.md).

A scenario that validates must give a job that ends in bounded time and memory. Each bound is
one constant here: the scenario format uses them as per-key maxima (vsplan.scenario), and
``check_work`` checks those that combine keys (steps, the NLP size, the dense check) against
a budget, raising ``FieldError`` with the key to change: ``control.dt: 1e-07 gives 3e+08
steps (limit 1e+06)``. ``LIMITS`` lists every bound with its reason for the reference docs.
Work estimates count the planner's rows as vsplan.planner builds them (docs/design.md §7),
an upper bound (every pair of entities, every entity/obstacle pair).
"""

from __future__ import annotations

import math
import os

from .spec import FieldError

MAX_ENTITIES = 100  # spheres + points
MAX_OBSTACLES = 50
MAX_LENGTH = 1e9  # |coordinate|, radius, box side, length margin (scenario units)
MIN_LENGTH = 1e-9  # radius, box side (scenario units)
MAX_ROTVEC = 1e3  # rad, each component of a rotation vector
MAX_INTRINSIC = 1e7  # px, |entry of K|
MIN_FOCAL_PX = 1.0
MAX_PX = 1e5  # noise, image margin, tolerances (px); also the image side
MAX_DEGREE = 12
MAX_COLLOCATION = 1000
MAX_REFINEMENTS = 6
MAX_FINE_COLLOCATION = 4000  # collocation * 2**max_refinements
MIN_DENSE_SAMPLES = 101
DENSE_PER_INTERVAL = 4  # dense samples per collocation interval, at least
MAX_DENSE_SAMPLES = 100_001
MAX_STARTS = 64
MAX_ITERATIONS = 100_000  # planner and estimation iteration limits
MAX_TIME_S = 1e6  # durations and time limits (s)
MAX_STEPS = 1_000_000
MAX_FRAMES = 10_000
MAX_RENDER_PIXELS = 2**23  # width x height with measurement: rendered (4K UHD fits)
MAX_NLP_ENTRIES = 1e7  # constraint-Jacobian entries at the finest grid (~300 B each, measured)
MAX_DENSE_CELLS = 5e7  # margin rows x dense samples (float64: 400 MB)
MAX_STEP_CELLS = 5e7  # control steps x (margin rows + features) of one run
MAX_GAIN_DT = 2.0  # gain x dt below it: the discrete error e <- (1 - gain dt) e shrinks
MAX_SUPERSAMPLE = 16  # vsplan render --supersample: rays per pixel side
MAX_RENDER_RAYS = 16 * MAX_RENDER_PIXELS  # vsplan render: pixels x supersample^2 (4K at 4 x 4)
MAX_BLUR_PX = 50.0  # vsplan render --blur (the filter costs pixels x 8 sigma per axis)
MAX_GREY_NOISE = 255.0  # vsplan render --noise (std, grey levels: beyond, the image is noise)
MAX_CAMPAIGN_RUNS = 100_000  # runs of a campaign, all scenes (its task list is held in memory)
WORKERS_PER_CORE = 4  # vsplan campaign --workers, --dask local:N: each an interpreter (0.1-0.2 GB)

LIMITS = (
    ("target.spheres + target.points", f"<= {MAX_ENTITIES}", "the planner has one occlusion "
     "row per pair of entities at every collocation point (n(n-1)/2), and validation checks "
     "every pair"),
    ("obstacles", f"<= {MAX_OBSTACLES}", "one visibility plane per (entity, obstacle) pair "
     "and collocation point"),
    ("coordinates, radii, sizes, length margins", f"|x| <= {MAX_LENGTH:g}", "squared "
     "distances stay exact to 1e-16 relative and far from float overflow; change `units` "
     "for larger scenes"),
    ("radii, box sides", f">= {MIN_LENGTH:g}", "with coordinates within "
     f"{MAX_LENGTH:g}, a sphere's image (second moments ~ (f r / z)^2 px^2) stays far above "
     "float underflow; a radius of 1e-160 made them 0 and the simulated outline undefined"),
    ("rotvec components", f"|r| <= {MAX_ROTVEC:g} rad", "beyond, the angle itself is known "
     "to less than 1e-13 rad; any rotation has |rotvec| <= pi"),
    ("camera.K, K_estimated", f"|entries| <= {MAX_INTRINSIC:g} px, fx, fy >= "
     f"{MIN_FOCAL_PX:g} px", "a focal length below 1 px maps the whole field of view into a "
     "pixel; the estimator's pixel residuals lose their meaning"),
    ("camera.image_size", f"<= {MAX_PX:g} px a side; width x height <= {MAX_RENDER_PIXELS} "
     "with estimation.measurement: rendered or with images", "the rendered model rasterises "
     "each sphere's bounding box, up to the whole image, at every control step; detection "
     "holds ~17 bytes a pixel (a 12000 x 12000 image: 2.4 GB)"),
    ("noise, image margin, tolerances (px)", f"<= {MAX_PX:g} px", "larger than any image"),
    ("planner.degree.*", f"<= {MAX_DEGREE}", "the monomial path basis on [0, 1] has a Gram "
     "matrix (Hilbert) whose condition number reaches 1e16, double precision, beyond it"),
    ("planner.collocation", f"<= {MAX_COLLOCATION}, and collocation x 2^max_refinements <= "
     f"{MAX_FINE_COLLOCATION}", "NLP rows and build time grow linearly with the grid; each "
     "refinement doubles it"),
    ("planner.max_refinements", f"<= {MAX_REFINEMENTS}", "see collocation"),
    ("planner.dense_samples", f">= max({MIN_DENSE_SAMPLES}, {DENSE_PER_INTERVAL} (collocation "
     f"+ 1) + 1), <= {MAX_DENSE_SAMPLES}", "the dense check must sample between the "
     "collocation points, which the NLP already enforces, or 'verified densely' means "
     "nothing (2 samples let a plan overlap two spheres by 8 deg)"),
    ("planner.starts", f"<= {MAX_STARTS}", "each start is one more solve"),
    ("planner.max_iter, planner.iteration_budget, estimation.max_iter", f"<= {MAX_ITERATIONS}",
     "iteration limits must bound the work"),
    ("NLP size (estimate)", f"<= {MAX_NLP_ENTRIES:g} constraint-Jacobian entries at the finest "
     "grid", "rows per point (5n + n(n-1)/2 + clearance + separating planes) x grid x "
     "variables; IPOPT's memory grows with it"),
    ("dense check (estimate)", f"margin rows x dense_samples <= {MAX_DENSE_CELLS:g}",
     "the margins are evaluated at once (float64: 400 MB)"),
    ("control: (duration + regulation_time) / dt", f"<= {MAX_STEPS} steps, and steps x "
     f"(margin rows + features) <= {MAX_STEP_CELLS:g}", "every step is recorded and checked "
     "against every margin of the true scene"),
    ("control.lambda1 x dt, regulation_gain x dt", f"< {MAX_GAIN_DT:g}", "the discrete "
     "error e <- (1 - gain dt) e no longer shrinks from 2 on (it oscillates from 1 on)"),
    ("control.duration, regulation_time, planner.max_cpu_time", f"<= {MAX_TIME_S:g} s",
     "finite steps and time"),
    ("control.desired_frames, max_desired_frames", f"<= {MAX_FRAMES}", "each frame is one "
     "simulated image"),
    ("file size, YAML nesting", "512 KiB, 64 levels", "read once, parsed without deep recursion"),
)


def cores() -> int:
    """The CPU cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def max_workers() -> int:
    """The most worker processes a campaign may start (WORKERS_PER_CORE per core)."""
    return WORKERS_PER_CORE * cores()


def _g(x: float) -> str:
    return f"{x:.3g}"


def planner_rows(n_spheres: int, n_points: int, boxes: int, balls: int,
                 visibility: bool) -> tuple[int, int, int]:
    """(NLP rows, report rows, separating planes) per collocation point, at most."""
    n = n_spheres + n_points
    pairs = n * (n - 1) // 2
    sight = n * (boxes + balls) if visibility else 0
    nlp = 5 * n + pairs + n_spheres + balls + 10 * boxes + 11 * sight
    report = 5 * n + pairs + n_spheres + balls + boxes + sight
    return nlp, report, boxes + sight


def check_work(s) -> None:
    """Bounds that combine keys of a Scenario (docs/scenario.md, Limits); FieldError."""
    tgt, cam, p, c = s.target, s.camera, s.planner, s.control
    ns, npt = len(tgt.spheres), len(tgt.points)
    if ns + npt > MAX_ENTITIES:
        raise FieldError("target", f"has {ns} spheres and {npt} points; the limit is "
                         f"{MAX_ENTITIES} entities in all")
    for key in ("K", "K_estimated"):
        K = getattr(cam, key)
        f = min(float(K[0][0]), float(K[1][1]))
        if not f >= MIN_FOCAL_PX:
            raise FieldError(f"camera.{key}", f"focal lengths fx, fy must be >= "
                             f"{MIN_FOCAL_PX:g} px, got {_g(f)}")
    raster = ("images (detection)" if s.images is not None else "estimation.measurement: "
              "rendered" if s.estimation.measurement == "rendered" else None)
    if raster and cam.width * cam.height > MAX_RENDER_PIXELS:
        raise FieldError("camera.image_size", f"{cam.width}x{cam.height} = "
                         f"{cam.width * cam.height} pixels is more than {MAX_RENDER_PIXELS} "
                         f"for {raster}")
    fine = p.collocation * 2**p.max_refinements
    if fine > MAX_FINE_COLLOCATION:
        raise FieldError("planner.collocation", f"{p.collocation} with {p.max_refinements} "
                         f"refinements gives {fine} points at the finest grid (limit "
                         f"{MAX_FINE_COLLOCATION}); lower collocation or max_refinements")
    least = max(MIN_DENSE_SAMPLES, DENSE_PER_INTERVAL * (p.collocation + 1) + 1)
    if p.dense_samples < least:
        raise FieldError("planner.dense_samples", f"{p.dense_samples} samples cannot verify "
                         f"a plan densely: needs >= {least} (>= {DENSE_PER_INTERVAL} per "
                         f"interval of planner.collocation = {p.collocation}, and >= "
                         f"{MIN_DENSE_SAMPLES})")
    boxes = sum(ob.kind == "box" for ob in s.obstacles)
    balls = len(s.obstacles) - boxes
    nlp, report, planes = planner_rows(ns, npt, boxes, balls, p.visibility)
    n_path = 3 * (p.degree_rotation - 1 + p.degree_translation - 1)
    entries = fine * (nlp * n_path + 4 * (nlp - 5 * (ns + npt)))
    if entries > MAX_NLP_ENTRIES:
        raise FieldError("planner", f"the NLP would have about {_g(fine * nlp)} constraint rows "
                         f"and {_g(entries)} Jacobian entries at the finest grid ({fine} "
                         f"points; limit {MAX_NLP_ENTRIES:g}): fewer entities or obstacles, "
                         "lower degrees, collocation or max_refinements")
    if report * p.dense_samples > MAX_DENSE_CELLS:
        raise FieldError("planner.dense_samples", f"{p.dense_samples} samples x {report} "
                         f"margin rows = {_g(report * p.dense_samples)} values (limit "
                         f"{MAX_DENSE_CELLS:g})")
    for gain in ("lambda1", "regulation_gain"):
        if not getattr(c, gain) * c.dt < MAX_GAIN_DT:
            raise FieldError(f"control.{gain}", f"{_g(getattr(c, gain))} 1/s x control.dt "
                             f"{_g(c.dt)} s = {_g(getattr(c, gain) * c.dt)} >= {MAX_GAIN_DT:g}: "
                             "the discrete control would diverge")
    steps = (c.duration + c.regulation_time) / c.dt
    if not steps <= MAX_STEPS:
        raise FieldError("control.dt", f"{_g(c.dt)} gives {_g(steps)} steps over duration + "
                         f"regulation_time = {_g(c.duration + c.regulation_time)} s (limit "
                         f"{MAX_STEPS:g})")
    cells = math.ceil(steps) * (report + tgt.feature_size)
    if cells > MAX_STEP_CELLS:
        raise FieldError("control.dt", f"{_g(c.dt)} gives {_g(steps)} steps x "
                         f"{report + tgt.feature_size} margins and features = {_g(cells)} "
                         f"recorded values (limit {MAX_STEP_CELLS:g})")
