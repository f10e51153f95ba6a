"""vsplan.planner on the paper's scenes and on random scenes, re-checked by independent oracles.

Every returned plan is judged by tests/plan_oracle.py, not by vsplan.constraints: silhouettes
ray-cast through pixel centres with K_estimated, points projected by perspective division, box
surfaces sampled densely, the geometry moved into the camera frame by our own transforms. The
raster tolerance (a violation larger than 1 px is caught) is explained in plan_oracle.py.
Each paper scene is solved once per module (module-scoped fixtures).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from nlp_reference import unlifted_nlp
from oracles import project_point_pixel, silhouette_moments
from plan_oracle import (
    BoxSampler,
    box_corners,
    cayley_straight_line,
    check_image,
    compose,
    cone_gap_deg,
    in_frame,
    paper_scene,
    PAPER_SCENES,
    pose_is_clear,
    random_scene,
    separating_plane_clearance,
    shared_pixels,
    sphere_pixel_extremes,
    straight_line_is_clear,
    yaml_scene,
)
from vsplan import planner
from vsplan.constraints import obstacle_distance
from vsplan.geometry import Pose
from vsplan.scenario import SphereObstacle
from vsplan.target import Sphere, Target
from vsplan.transcription import Selection

THREE, OBSTACLE = "paper_three_spheres", "paper_sphere_points_obstacle"
W_ORACLE = np.linspace(0.0, 1.0, 64)  # >= 50 path parameters for the oracle re-check
DENSE_TOL = {"px": 0.05, "length": 1e-3, "deg": 1e-3}  # between the planner's 2001 dense samples


# --- fixtures ----------------------------------------------------------------------------------

class Solved:
    """A scene, its problem in F°, and a plan with the wall time it took."""

    def __init__(self, name: str, solver: str = "ipopt"):
        self.scenario, self.source = paper_scene(name)
        sc = self.scenario
        self.problem = planner.problem_from_scenario(sc, sc.initial, sc.desired)
        t0 = time.perf_counter()
        self.plan = planner.plan_path(self.problem, solver=solver)
        self.wall_s = time.perf_counter() - t0


@pytest.fixture(scope="module")
def three():
    return Solved(THREE)


@pytest.fixture(scope="module")
def three_sqp():
    return Solved(THREE, "sqpmethod")


@pytest.fixture(scope="module")
def obstacle():
    return Solved(OBSTACLE)


@pytest.fixture(params=[THREE, OBSTACLE])
def solved(request, three, obstacle):
    return three if request.param == THREE else obstacle


def world_geometry(sc):
    """(sphere centres, radii, points, boxes) of a scenario in its world frame."""
    spheres = np.array([s.center for s in sc.target.spheres]).reshape(-1, 3)
    radii = np.array([s.radius for s in sc.target.spheres])
    points = np.array([p.center for p in sc.target.points]).reshape(-1, 3)
    boxes = [ob for ob in sc.obstacles if ob.kind == "box"]
    return spheres, radii, points, boxes


def camera_world_pose(sc, pose_f0: Pose):
    """A pose planned in F° (the initial camera frame) expressed in the world."""
    return compose(sc.initial.R, sc.initial.t, pose_f0.R, pose_f0.t)


# --- the shipped scenes are the ones of docs/design.md §6 ----------------------------------------------

@pytest.mark.parametrize("name", [THREE, OBSTACLE])
def test_shipped_yaml_scene_matches_design_section6(name):
    sc = yaml_scene(name)
    ref = PAPER_SCENES[name]()
    assert np.allclose(sc.camera.K_estimated, ref.camera.K_estimated)
    assert np.allclose(sc.camera.K, ref.camera.K)
    assert (sc.camera.width, sc.camera.height) == (800, 600)
    for a, b in [(sc.initial, ref.initial), (sc.desired, ref.desired)]:
        assert np.allclose(a.R, b.R, atol=1e-12) and np.allclose(a.t, b.t)
    assert np.allclose(sc.target.centers, ref.target.centers) and np.allclose(sc.target.radii, ref.target.radii)
    assert len(sc.target.spheres) == len(ref.target.spheres)
    assert len(sc.obstacles) == len(ref.obstacles)
    for a, b in zip(sc.obstacles, ref.obstacles):
        assert a.kind == b.kind and np.allclose(a.center, b.center) and np.allclose(a.size, b.size)
        assert np.allclose(a.R, b.R)
    # The margins are the scene's choice (docs/design.md §6 does not fix them); the tests use them.


# --- the paper scenes plan, and the straight line does not -----------------------------------------

def test_paper_scenes_plan_with_ipopt_and_pass_the_dense_check(solved):
    plan, cfg = solved.plan, solved.problem.config
    assert plan.success, plan.message
    assert plan.status == "success" and plan.solver == "ipopt"
    assert plan.solver_status == "Solve_Succeeded"
    assert plan.dense_check.satisfied and plan.dense_check.samples >= 2000
    assert plan.dense_check.worst_margin >= 0
    m = cfg.margins
    required = {"fov": m.image_px, "occlusion": m.occlusion_deg, "collision": m.clearance,
                "depth": m.depth, "visibility": getattr(m, "visibility", 0.0)}
    for kind, value in plan.min_margin.items():
        assert value >= required[kind] - 1e-9, (kind, value)
    assert plan.violations == []
    assert np.isfinite(plan.objective) and plan.iterations > 0


def straight_line_world(sc, w):
    """Camera pose in the world at w of the straight line from F° to F* (SciPy rotations)."""
    R_end = sc.initial.R.T @ sc.desired.R
    t_end = sc.initial.R.T @ (sc.desired.t - sc.initial.t)
    return compose(sc.initial.R, sc.initial.t, *cayley_straight_line(R_end, t_end, w))


@pytest.mark.parametrize("name,kind,what", [(THREE, "occlusion", "sphere"), (OBSTACLE, "collision", "box")])
def test_straight_line_violates_the_paper_scenes(name, kind, what, three, obstacle):
    """The planner does real work: q and t linear in w break a constraint (§4.2 occlusion,
    §4.1 collision with the box), both by the planner's margins and by the oracle."""
    s = three if name == THREE else obstacle
    viol, _ = planner.straight_line_margins(s.problem)
    assert any(v["kind"] == kind and what in v["constraint"] and v["margin"] < v["required"]
               for v in viol), viol
    sc = s.scenario
    spheres, radii, _, boxes = world_geometry(sc)
    ws = np.linspace(0, 1, 201)
    if kind == "occlusion":
        worst = np.inf
        for w in ws:
            C = in_frame(*straight_line_world(sc, w), spheres)
            worst = min(worst, min(cone_gap_deg(C[i], radii[i], C[j], radii[j])
                                   for i in range(len(C)) for j in range(i + 1, len(C))))
        assert worst < 0  # two viewing cones overlap: one sphere hides part of another
    else:
        sampler = BoxSampler(boxes[0].center, boxes[0].size, boxes[0].R, 0.1)
        d = sampler.distance(np.array([straight_line_world(sc, w)[1] for w in ws]))
        assert d.min() < 0  # the camera centre goes through the box


def test_straight_line_occlusion_shows_as_shared_pixels(three):
    """Ray casting at the planner's worst straight-line w: pixels hit by two spheres."""
    viol, _ = planner.straight_line_margins(three.problem)
    v = next(v for v in viol if v["kind"] == "occlusion")
    i, j = (int(s.split("[")[1].rstrip("]")) for s in v["constraint"].split()[1].split("/"))
    sc = three.scenario
    R, t = straight_line_world(sc, v["w"])
    spheres, radii, _, _ = world_geometry(sc)
    C = in_frame(R, t, spheres)
    assert shared_pixels(sc.camera.K_estimated, sc.camera.width, sc.camera.height,
                         C[i], radii[i], C[j], radii[j]) > 100


# --- oracle re-check of the returned plans ----------------------------------------------------------

def oracle_recheck(sc, plan, ws=W_ORACLE) -> dict:
    """Re-check a plan at path parameters ws by the oracles alone; AssertionError on a violation.

    Silhouettes ray-cast with K_estimated share no pixel and stay (with the points) inside the
    image by the margin (raster: violations > 1 px caught; exact extremes: 0.05 px); viewing
    cones of all entity pairs are apart by the occlusion margin (own angle formula); the camera
    centre keeps its clearance from target spheres and boxes (surface sampled every 0.05);
    with the visibility constraint, no box comes closer to a viewing cone than its margin.
    Returns the smallest measured margin of each kind.
    """
    m = sc.planner.margins
    K, width, height = sc.camera.K_estimated, sc.camera.width, sc.camera.height
    spheres, radii, points, boxes = world_geometry(sc)
    samplers = [BoxSampler(b.center, b.size, b.R, 0.05) for b in boxes]
    visibility = any(name.startswith("visibility") for name in plan.margins)
    worst = {"fov raster (px)": np.inf, "fov exact (px)": np.inf, "occlusion (deg)": np.inf,
             "clearance": np.inf, "visibility": np.inf}
    for w in ws:
        R, t = camera_world_pose(sc, plan.pose(w))
        C, P = in_frame(R, t, spheres), in_frame(R, t, points)
        # Our frames agree with the planner's camera-frame centres (entity order: spheres, points).
        assert np.allclose(np.vstack([C, P]), plan.centers_cam(w), atol=1e-9)
        assert np.all(C[:, 2] > radii) and np.all(P[:, 2] > 0), w
        img = check_image(K, width, height, C, radii, P)
        assert all(n == 0 for n in img.shared_pixels.values()), (w, img.shared_pixels)
        assert not any(img.point_on_blob.values()) and not any(img.point_hidden.values()), w
        assert not any(img.point_pixel_in_mask.values()), w
        assert np.all(img.sphere_raster_margin >= m.image_px), (w, img.sphere_raster_margin)
        assert np.all(img.sphere_exact_margin >= m.image_px - DENSE_TOL["px"]), w
        assert np.all(img.point_margin >= m.image_px - DENSE_TOL["px"]), (w, img.point_margin)
        E, r = np.vstack([C, P]), np.concatenate([radii, np.zeros(len(P))])
        gaps = [cone_gap_deg(E[i], r[i], E[j], r[j]) for i in range(len(E)) for j in range(i + 1, len(E))]
        assert min(gaps) >= m.occlusion_deg - DENSE_TOL["deg"], (w, gaps)
        clear = np.linalg.norm(C, axis=1) - radii  # camera centre to target-sphere surfaces
        for smp in samplers:
            clear = np.append(clear, smp.distance(t))
        assert np.all(clear >= m.clearance - DENSE_TOL["length"]), (w, clear)
        if visibility:
            for smp in samplers:
                for c, rr in zip(E, r):  # camera frame -> back to the world for the sampler
                    d = smp.sight_distance(t, R @ c + t, rr)
                    assert d >= m.visibility - DENSE_TOL["length"], (w, c, d)
                    worst["visibility"] = min(worst["visibility"], d)
        worst["fov raster (px)"] = min(worst["fov raster (px)"], float(img.sphere_raster_margin.min()))
        worst["fov exact (px)"] = min(worst["fov exact (px)"], float(np.concatenate(
            [img.sphere_exact_margin.ravel(), img.point_margin.ravel()]).min()))
        worst["occlusion (deg)"] = min(worst["occlusion (deg)"], min(gaps))
        worst["clearance"] = min(worst["clearance"], float(clear.min()))
    return worst


def test_returned_plans_pass_the_oracle_recheck(solved, record_error):
    sc, plan = solved.scenario, solved.plan
    assert plan.success
    worst = oracle_recheck(sc, plan)
    m = sc.planner.margins
    required = {"fov raster (px)": m.image_px, "fov exact (px)": m.image_px,
                "occlusion (deg)": m.occlusion_deg, "clearance": m.clearance,
                "visibility": getattr(m, "visibility", 0.0)}
    for kind, value in worst.items():
        if np.isfinite(value):  # one call per name: the conftest summary shows this value
            record_error(f"oracle slack {kind}, {sc.name} (min margin - required)", value - required[kind])


def test_oracle_recheck_rejects_the_straight_line(solved):
    """The re-check can fail: the same plan object with all coefficients zero (the straight
    line) is rejected (shared pixels in §4.2, the camera inside the box in §4.1)."""
    line = replace(solved.plan, x=np.zeros_like(solved.plan.x))
    with pytest.raises(AssertionError):
        oracle_recheck(solved.scenario, line, ws=np.linspace(0, 1, 41))


def test_oracle_margins_match_the_planner_report(solved, record_error):
    """The planner's reported minimum fov margin (px) is the exact-extreme minimum over w."""
    sc, plan = solved.scenario, solved.plan
    spheres, radii, points, _ = world_geometry(sc)
    K, width, height = sc.camera.K_estimated, sc.camera.width, sc.camera.height
    C, P = [], []
    for wv in np.linspace(0, 1, 2001)[::4]:  # every 4th point of the planner's dense grid
        R, t = camera_world_pose(sc, plan.pose(wv))
        C.append(in_frame(R, t, spheres))
        P.append(in_frame(R, t, points))
    C, P = np.vstack(C), np.vstack(P)
    e = sphere_pixel_extremes(K, C, np.tile(radii, len(C) // len(radii)))
    vals = [e[:, 0], width - e[:, 1], e[:, 2], height - e[:, 3]]
    if len(P):
        uv = project_point_pixel(K, P)
        vals += [uv[:, 0], width - uv[:, 0], uv[:, 1], height - uv[:, 1]]
    lo = float(min(np.min(v) for v in vals))
    # On a subset of the planner's grid: the oracle minimum is >= the report, and close to it.
    assert lo >= plan.min_margin["fov"] - 1e-6
    assert lo - plan.min_margin["fov"] < 0.1
    record_error("planner fov report vs exact extremes (px)", lo - plan.min_margin["fov"])


def test_separating_planes_certify_the_box_clearance(obstacle, record_error):
    """The plan's plane variables are valid certificates: |n| <= 1, box vertices behind, camera
    centre >= the clearance in front; where the constraint is active the certificate equals
    the exact distance (box_distance and an independent SciPy max-over-planes solve)."""
    sc, plan, problem = obstacle.scenario, obstacle.plan, obstacle.problem
    box = [ob for ob in sc.obstacles if ob.kind == "box"][0]
    V = in_frame(sc.initial.R, sc.initial.t, box_corners(box.center, box.size, box.R))  # F°
    sel = plan.selection  # adaptive: the points and the rows held at each
    grid = np.asarray(sel.w) if sel is not None else np.arange(1, plan.collocation + 1) / (plan.collocation + 1)
    N = len(grid)
    size = 3 * (plan.degree[0] - 1 + plan.degree[1] - 1)
    S = np.asarray(plan.x[size:], float)
    assert S.size % (4 * N) == 0
    n_sep = S.size // (4 * N)
    S = S.reshape(N, n_sep, 4)  # planner layout: point j, plane k -> X[size + 4 (j n_sep + k) ...]
    box_row = list(plan.margins).index("collision camera/obstacle box[0]")
    held = [sel is None or box_row in sel.rows[j] for j in range(N)]
    assert sum(held) >= 3
    grid, S = grid[held], S[held]
    cert, exact = [], []
    need = planner.NLP_MARGIN_INFLATION * sc.planner.margins.clearance
    for j, w in enumerate(grid):
        n, b = S[j, 0, :3], S[j, 0, 3]  # box 0's collision plane comes first
        t = plan.pose(w).t
        assert n @ n <= 1 + 1e-6
        assert np.all(V @ n <= b + 1e-6)
        c = float(n @ t - b) / max(1.0, float(np.linalg.norm(n)))
        assert c >= need - 1e-5
        cert.append(c)
        _, t_world = camera_world_pose(sc, plan.pose(w))
        exact.append(obstacle_distance(t_world, box))
    cert, exact = np.array(cert), np.array(exact)
    assert np.all(exact >= cert - 1e-6)  # a plane certificate is a lower bound
    k = int(np.argmin(exact))
    record_error("separating-plane certificate vs box_distance at the active point", exact[k] - cert[k])
    assert exact[k] - cert[k] < 1e-3
    t = plan.pose(grid[k]).t
    assert separating_plane_clearance(t, V) == pytest.approx(exact[k], abs=1e-6)


# --- the plan object: poses and features ----------------------------------------------------------

def test_planned_rotation_is_in_SO3_and_ends_are_exact(solved):
    sc, plan = solved.scenario, solved.plan
    for w in np.linspace(0, 1, 101):
        R = plan.pose(w).R
        assert np.max(np.abs(R.T @ R - np.eye(3))) < 1e-12 and np.linalg.det(R) == pytest.approx(1, abs=1e-12)
    p0, p1 = plan.pose(0.0), plan.pose(1.0)
    assert np.allclose(p0.R, np.eye(3), atol=1e-14) and np.allclose(p0.t, 0, atol=1e-14)
    assert np.allclose(p1.R, sc.initial.R.T @ sc.desired.R, atol=1e-12)
    assert np.allclose(p1.t, sc.initial.R.T @ (sc.desired.t - sc.initial.t), atol=1e-10)


def test_feature_derivatives_by_ad_match_central_differences(solved, record_error):
    plan = solved.plan
    rng = np.random.default_rng(1)
    h = 1e-6
    worst = 0.0
    for w in [*rng.uniform(0.01, 0.99, 12), 0.5]:
        fd = (plan.features(w + h) - plan.features(w - h)) / (2 * h)
        ad = plan.dfeatures_dw(w)
        worst = max(worst, float(np.max(np.abs(fd - ad) / (np.abs(ad) + 1e-3 * np.max(np.abs(ad))))))
    record_error("plan ds/dw AD vs central differences (rel)", worst)
    assert worst < 1e-6


def test_planned_features_match_silhouette_quadrature(solved, record_error):
    """s_p(w) = [xc, yc, s3] per sphere, [x, y] per point, from our own camera-frame centres."""
    sc, plan = solved.scenario, solved.plan
    spheres, radii, points, _ = world_geometry(sc)
    worst = 0.0
    for w in np.linspace(0, 1, 7):
        R, t = camera_world_pose(sc, plan.pose(w))
        C, P = in_frame(R, t, spheres), in_frame(R, t, points)
        ref = np.concatenate([*[silhouette_moments(c, r).feature() for c, r in zip(C, radii)],
                              *[p[:2] / p[2] for p in P]])
        worst = max(worst, float(np.max(np.abs(plan.features(w) - ref))))
    record_error("plan features vs silhouette quadrature (normalized)", worst)
    assert worst < 1e-10


# --- two backends ---------------------------------------------------------------------------------

def test_ipopt_and_sqpmethod_agree_on_three_spheres(three, three_sqp):
    a, b = three.plan, three_sqp.plan
    assert a.success and b.success, (a.message, b.message)
    assert b.solver == "sqpmethod" and b.dense_check.satisfied
    assert abs(a.objective - b.objective) <= 1e-3 * abs(a.objective)
    assert set(a.margins) == set(b.margins)
    for kind in a.min_margin:
        assert b.min_margin[kind] == pytest.approx(a.min_margin[kind], rel=1e-2, abs=1e-3)
    # Same path: poses agree along w.
    for w in np.linspace(0, 1, 11):
        assert np.allclose(a.pose(w).t, b.pose(w).t, atol=1e-2 * max(1.0, np.linalg.norm(a.pose(1).t)))




def test_sqpmethod_refuses_the_obstacle_scene_clearly(obstacle):
    """sqpmethod fails on separating-plane problems (measured: 10-140 s, then
    Search_Direction_Becomes_Too_Small), so it is refused at once with a message naming the
    setting to change, instead of running for minutes."""
    sc, _ = paper_scene(OBSTACLE)
    problem = planner.problem_from_scenario(sc, sc.initial, sc.desired)
    with pytest.raises(ValueError, match=r"planner\.solver: sqpmethod .* use solver: ipopt"):
        planner.plan_path(problem, solver="sqpmethod")


# --- random scenes ---------------------------------------------------------------------------------

N_RANDOM = 20
MIN_RANDOM_SUCCESSES = 16  # measured 18/20 (2 plan_failed: dips between collocation points)


def random_scenes(n: int, seed: int = 2024):
    """n seeded random scenes (plan_oracle.random_scene) whose ends satisfy every margin with
    some room and whose straight line does not (so that planning is needed), by the oracle."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        sc = random_scene(rng, collocation=25, starts=1, max_refinements=1)
        m = sc.planner.margins
        ends_ok = all(
            pose_is_clear(sc.camera.K_estimated, sc.camera.width, sc.camera.height,
                          in_frame(pose.R, pose.t, sc.target.centers), sc.target.radii,
                          m.image_px + 3, m.occlusion_deg + 1, m.clearance + 1)
            for pose in (sc.initial, sc.desired))
        if ends_ok and not straight_line_is_clear(sc):
            out.append(sc)
    return out


def test_random_scenes_plan_with_a_known_success_rate(record_error):
    """20 seeded random 3-5 sphere scenes whose straight line fails (N = 25, one start, one
    refinement): every success passes an oracle spot check, every failure is reported as one,
    and the success count stays near the measured 18/20 (MIN_RANDOM_SUCCESSES)."""
    scenes = random_scenes(N_RANDOM)
    successes = 0
    for sc in scenes:
        problem = planner.problem_from_scenario(sc, sc.initial, sc.desired)
        plan = planner.plan_path(problem)
        if not plan.success:
            assert plan.status in ("infeasible", "plan_failed") and plan.message
            assert plan.violations or plan.solver_status != "Solve_Succeeded"
            continue
        successes += 1
        assert plan.dense_check.satisfied
        m = sc.planner.margins
        K = sc.camera.K_estimated
        for w in np.linspace(0, 1, 9):
            R, t = camera_world_pose(sc, plan.pose(w))
            C = in_frame(R, t, sc.target.centers)
            r = sc.target.radii
            e = sphere_pixel_extremes(K, C, r)
            assert e[:, [0, 2]].min() >= m.image_px - DENSE_TOL["px"]
            assert e[:, 1].max() <= sc.camera.width - m.image_px + DENSE_TOL["px"]
            assert e[:, 3].max() <= sc.camera.height - m.image_px + DENSE_TOL["px"]
            for i in range(len(C)):
                for j in range(i + 1, len(C)):
                    assert shared_pixels(K, sc.camera.width, sc.camera.height, C[i], r[i], C[j], r[j]) == 0
    rate = successes / len(scenes)
    record_error("random scenes: failure rate", 1 - rate)
    print(f"random scenes: {successes}/{len(scenes)} planned")
    assert successes >= MIN_RANDOM_SUCCESSES, f"{successes}/{len(scenes)} random scenes planned"


# --- boundary violations ------------------------------------------------------------------------

def test_boundary_violations_are_caught_before_solving(three):
    """An entity outside the image, two images overlapping, or the camera inside an obstacle at
    w = 0 or 1 cannot be repaired by any path: status infeasible, the constraint named, no solve."""
    base = three.scenario
    spheres = list(base.target.spheres)
    cases = [
        # sphere[2] at the right border of the image seen from F*: fov at w = 1.
        (replace(base, target=Target([*spheres[:2], Sphere([17.0, 5.0, 20.0], 2.0)])),
         "fov sphere[2]", 1.0),
        # sphere[1] right behind sphere[0] as seen from F*: occlusion at w = 1.
        (replace(base, target=Target([spheres[0], Sphere([-12.5, 2.5, 30.0], 2.0), spheres[2]])),
         "occlusion sphere[0]/sphere[1]", 1.0),
        # a ball obstacle around the initial camera centre: collision at w = 0.
        (replace(base, obstacles=(SphereObstacle(base.initial.t + [0.5, 0, 0], 1.5),),
                 planner=replace(base.planner, collocation=5)),
         "collision camera/obstacle ball[0]", 0.0),
    ]
    for sc, name, w_end in cases:
        problem = planner.problem_from_scenario(sc, sc.initial, sc.desired)
        plan = planner.plan_path(problem)
        assert not plan.success and plan.status == "infeasible"
        assert "boundary" in plan.message and name in plan.message, plan.message
        assert plan.solver_status == "not_run" and plan.iterations == 0
        assert any(v["constraint"].startswith(name) and v["w"] == w_end for v in plan.violations)


def test_feasible_straight_line_is_returned_without_a_solve_and_is_optimal():
    """A short move from F° whose straight line passes every margin: the planner returns the
    line without solving, and IPOPT started from a bent path reaches the same objective
    (the line minimises the length objective over all paths with these ends)."""
    sc, _ = paper_scene(THREE)
    problem = replace(planner.problem_from_scenario(sc, sc.initial, sc.desired),
                      end=Pose(np.eye(3), [0.05, 0.0, 0.02]))
    plan = planner.plan_path(problem)
    assert plan.success and plan.iterations == 0 and plan.dense_check.satisfied
    assert np.allclose(plan.x, 0.0)
    st = planner._structure(problem)
    built = planner.build(st)
    values = planner._param_values(problem, st)
    bent = planner._solve_once(built, built.params.pack(values), values,
                               np.full(st.shape.size, 0.05))
    assert bent.solver_success
    assert bent.objective == pytest.approx(plan.objective, rel=1e-6)
    assert bent.objective > 0


# --- the assembled NLP derivatives and solver state -----------------------------------------------

def _reference_derivatives(built):
    """f, grad f, g, dg/dX and the Hessian of lam_f f + lam^T g of the unlifted NLP (X: path
    and separators, g the margins of nlp_fn at every point) by CasADi AD of the whole N-point
    graph (nlp_reference.unlifted_nlp)."""
    import casadi as ca

    nlp = unlifted_nlp(built)
    X, Pm, f, G = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
    lam_f, lam = ca.MX.sym("lf"), ca.MX.sym("lam", G.numel())
    L = lam_f * f + ca.dot(lam, G)
    return ca.Function("ref", [X, Pm, lam_f, lam],
                       [f, ca.gradient(f, X), G, ca.jacobian(G, X), ca.hessian(L, X)[0]])


@pytest.mark.parametrize("solver", ["ipopt", "sqpmethod"])
@pytest.mark.parametrize("scene, objective, selected", [("obstacle_course", "length", False),
                                                        ("obstacle_course", "length", True),
                                                        (THREE, "none", False),
                                                        (THREE, "length", True)])
def test_assembled_jacobian_and_hessian_match_ad_of_the_whole_graph(solver, scene, objective,
                                                                    selected, record_error):
    """The per-point blocks put together by planner.build equal AD of the full NLP (the
    obstacle course has boxes, a ball and visibility planes, so every separator block is
    exercised; three spheres has none; `selected`: an exchange selection whose points hold
    every row, one row (one of them at two points, by its own functions), or two), and the gradient is dense
    as IPOPT reads it. IPOPT's NLP of a selection is lifted (pose numbers Y of every point as
    variables, with equality rows Y = Y(x)): its derivatives equal AD of its own whole graph, and on the
    manifold Y = Y(x) its margins, gradient, Jacobian and Hessian reduced by dY/dx (differences
    of Y(x), which is affine) equal the unlifted NLP's, so both are the same problem."""
    import casadi as ca

    sc = yaml_scene(scene)
    problem = planner.problem_from_scenario(sc, sc.initial, sc.desired)
    st = replace(planner._structure(problem), collocation=4, solver=solver, objective=objective)
    sel = None
    if selected:
        kinds = [r.kind for r in planner.margin_model(st).rows]
        n = len(kinds)
        two = ((kinds.index("collision"), kinds.index("visibility")) if "visibility" in kinds
               else (n - 2, n - 1))  # a box's and a visibility row (their separators)
        # row 0 alone at two points: evaluated there by its own functions (ROW_FUNCTIONS_FROM)
        sel = Selection((0.2, 0.35, 0.5, 0.65, 0.8),
                        (tuple(range(n)), (0,), two, (two[1],), (0,)))
    built = planner.build(st, sel)
    if selected:  # row 0's own functions at points 1 and 4, the group at the others
        pf = planner._point_functions(st, solver == "ipopt")
        units = planner._row_units(st, sel, pf[5], pf[6], len(sel.w), solver == "ipopt")
        assert [u[4].tolist() for u in units] == [[1, 4], [0, 2, 3]]
    assert (planner.n_separators(st) > 0) == (scene == "obstacle_course")
    assert (built.n_lift > 0) == (solver == "ipopt" and selected)
    values = planner._param_values(problem, st)
    pvec = built.params.pack(values)
    n_path, n_x, n_g, n_l = st.shape.size, built.n_x, built.n_g, built.n_lift
    ref = _reference_derivatives(built)
    nlp = built.nlp
    Xl, lam_l = nlp["x"], ca.MX.sym("lam", n_g + n_l)
    whole = ca.Function("whole", [Xl, nlp["p"], lam_l], [
        ca.gradient(nlp["f"], Xl), nlp["g"], ca.jacobian(nlp["g"], Xl),
        ca.hessian(0.7 * nlp["f"] + ca.dot(lam_l, nlp["g"]), Xl)[0]])
    solver_fn = built.solver()
    names = ("nlp_grad_f", "nlp_jac_g") if solver == "ipopt" else ("nlp_jac_fg",)
    rng = np.random.default_rng(5)
    worst, worst_lifted = 0.0, 0.0
    for _ in range(3):
        x = 0.3 * rng.normal(size=n_x)
        lam = rng.normal(size=n_g)
        rows = np.arange(n_g) if sel is None else built.rows_index  # the NLP's among all
        lam_all = np.zeros(len(built.grid) * built.nlp_fn.size1_out(0))
        lam_all[rows] = lam
        f0, gf0, g0, J0, H0 = (np.array(v) for v in ref(x, pvec, 0.7, lam_all))
        g0, J0 = g0.ravel()[rows], J0[rows]
        if n_l:  # the lifted point on the manifold, and dX_lifted/dx = [I; dY/dx]
            y = lambda v: np.array(built.lift_fn(v[:n_path], pvec)).ravel()  # noqa: E731
            xl = np.concatenate([x, y(x)])
            # Y(x) is affine: a difference with a unit step is its derivative, exactly
            Z = np.vstack([np.eye(n_x), np.column_stack([y(x + e) - y(x) for e in np.eye(n_x)])])
            lam_full = np.concatenate([lam, rng.normal(size=n_l)])  # any equality multipliers
        else:
            xl, Z, lam_full = x, np.eye(n_x), lam
        if solver == "ipopt":
            f1, gf1 = solver_fn.get_function(names[0])(xl, pvec)
            g1, J1 = solver_fn.get_function(names[1])(xl, pvec)
        else:
            f1, gf1, g1, J1 = solver_fn.get_function(names[0])(xl, pvec)
        assert solver_fn.get_function(names[0]).sparsity_out(1).is_dense()
        H1 = np.array(solver_fn.get_function("nlp_hess_l")(xl, pvec, 0.7, lam_full))
        gf1, g1, J1 = np.array(gf1).ravel(), np.array(g1).ravel(), np.array(J1)
        # the lifted NLP against AD of its own whole graph
        gfw, gw, Jw, Hw = (np.array(v) for v in whole(xl, pvec, lam_full))
        Hw = np.triu(Hw) if solver == "ipopt" else Hw
        for a, b in ((gfw.ravel(), gf1), (gw.ravel(), g1), (Jw, J1)):
            worst_lifted = max(worst_lifted, float(np.abs(a - b).max()))
        worst_lifted = max(worst_lifted, float(np.abs(Hw - H1).max()) / max(1.0, np.abs(Hw).max()))
        # reduced to the unlifted variables, against the unlifted NLP
        if solver == "ipopt":
            H1 = H1 + np.triu(H1, 1).T
            H0 = np.triu(H0)
        H1 = np.triu(Z.T @ H1 @ Z) if solver == "ipopt" else Z.T @ H1 @ Z
        scale = max(1.0, np.abs(H0).max())
        assert np.abs(g1[n_g:]).max(initial=0.0) < 1e-12  # on the manifold
        assert np.abs(J1[n_g:] @ Z).max(initial=0.0) < 1e-8  # the equality rows hold along it
        for a, b in ((f0, f1), (gf0.ravel(), Z.T @ gf1), (g0.ravel(), g1[:n_g]), (J0, J1[:n_g] @ Z)):
            worst = max(worst, float(np.abs(np.array(a) - np.array(b)).max()))
        worst = max(worst, float(np.abs(H0 - H1).max()) / scale)
    record_error(f"assembled NLP derivatives vs whole-graph AD ({solver}, {scene})", worst)
    kind = "lifted" if n_l else "unlifted"
    record_error(f"{kind} NLP derivatives vs AD of its own whole graph ({solver}, {scene})",
                 worst_lifted)
    assert worst < 1e-10 and worst_lifted < 1e-10


@pytest.mark.parametrize("solver", ["ipopt", "sqpmethod"])
def test_a_plan_does_not_depend_on_what_was_solved_before(solver):
    """Solvers keep state between calls (qpOASES hot-starts): the same problem must give the
    same numbers whether or not another problem was solved first."""
    a, b = random_scenes(2, seed=11)
    pa = planner.problem_from_scenario(a, a.initial, a.desired)
    pb = planner.problem_from_scenario(b, b.initial, b.desired)
    first = planner.plan_path(pb, solver=solver)
    planner.plan_path(pa, solver=solver)
    again = planner.plan_path(pb, solver=solver)
    assert first.status == again.status
    assert np.array_equal(first.x, again.x)


def test_sqpmethod_falls_back_to_an_ipopt_warm_start(monkeypatch, three):
    """When sqpmethod fails from the guess itself, the attempt is re-made from IPOPT's
    coarse solution, and its time counts every solve made."""
    problem = three.problem
    st = replace(planner._structure(problem), solver="sqpmethod")
    built = planner.build(st)
    values = planner._param_values(problem, st)
    pvec = built.params.pack(values)
    real = planner._solve_once
    calls = []

    def failing_first(b, *args, **kwargs):
        out = real(b, *args, **kwargs)
        calls.append(b.structure.solver)
        if len(calls) == 1:
            return replace(out, solver_success=False, solver_status="forced failure")
        return out

    reference = real(planner.build(replace(st, solver="ipopt")), pvec, values, np.zeros(st.shape.size))
    monkeypatch.setattr(planner, "_solve_once", failing_first)
    a = planner._solve_start(built, pvec, values, np.zeros(st.shape.size))
    assert calls == ["sqpmethod", "ipopt", "sqpmethod"]
    assert a.solver_success and a.objective == pytest.approx(reference.objective, rel=1e-6)


def test_warm_started_replan_reaches_the_cold_optimum_in_fewer_iterations(three):
    """A re-plan with the goal moved by 1 %, warm-started from the previous plan (path,
    multipliers), ends at the optimum an independent cold solve finds, in fewer iterations
    (uniform transcription: the same NLP structure, so the multipliers carry over)."""
    uniform = replace(three.problem, config=replace(three.problem.config, transcription="uniform"))
    end = three.problem.end
    moved = replace(uniform, end=Pose(end.R, end.t * 1.01))
    cold = planner.plan_path(moved)
    warm = planner.plan_path(moved, warm_start=planner.plan_path(uniform))
    assert cold.success and warm.success, (cold.message, warm.message)
    assert warm.starts["warm_start"] is True and warm.dense_check.satisfied
    assert warm.objective == pytest.approx(cold.objective, rel=1e-6)
    assert abs(warm.objective - three.plan.objective) > 1e-4  # a different problem indeed
    assert warm.iterations < cold.iterations
    for w in np.linspace(0, 1, 11):
        assert np.allclose(warm.pose(w).t, cold.pose(w).t, atol=1e-3)


# --- route search: the order of the starts and when the screening stops -------------------------

@pytest.mark.parametrize("n", range(1, 13))
def test_detour_directions_spread_round_the_circle(n):
    """spread_order: a permutation of the n directions 2 pi k / n starting at 0, the second
    opposite the first, and every first m of them leave no gap wider than 2 ceil(n / m) steps
    (counted here on the circle, not by the planner's own rule)."""
    order = planner.spread_order(n)
    assert sorted(order) == list(range(n)) and order[0] == 0
    if n > 1:
        assert abs(order[1] - n / 2) <= 0.5
    for m in range(2, n + 1):
        ks = sorted(order[:m])
        gaps = np.diff(ks + [ks[0] + n])
        assert gaps.max() <= 2 * -(-n // m), (order, m, gaps)


def test_detour_guesses_follow_the_spread_order(obstacle):
    """The second detour guess bulges to the other side of the first (§4.1, 8 starts)."""
    st = planner._structure(obstacle.problem)
    values = planner._param_values(obstacle.problem, st)
    guesses = planner.initial_guesses(st, values, 8)
    k = 3 * st.shape.n_rot
    b = [g[k:k + 3] for g in guesses[1:]]  # b_0 of each detour, perpendicular to t_f
    cos = [float(np.dot(b[0], v) / np.linalg.norm(b[0]) / np.linalg.norm(v)) for v in b]
    assert np.isclose(cos[1], np.cos(2 * np.pi * 3 / 7)) and cos[1] == min(cos)
    assert np.allclose(guesses[0], 0)  # the straight line first


def test_settled_screening_finds_the_full_search_optimum(obstacle, monkeypatch):
    """§4.1: the screening stops once SCREEN_AGREE starts reached its best coarse optimum, and
    the plan is the one of the screening that solves every start."""
    plan = obstacle.plan
    assert plan.success and plan.starts["candidates"] == obstacle.scenario.planner.starts
    assert planner.SCREEN_AGREE <= plan.starts["tried"] < plan.starts["candidates"]
    monkeypatch.setattr(planner, "SCREEN_AGREE", 10**6)
    full = planner.plan_path(obstacle.problem)
    assert full.success and full.starts["tried"] == full.starts["candidates"]
    assert abs(plan.objective - full.objective) <= 1e-6 * full.objective
    assert plan.starts["objective_min"] == full.starts["objective_min"]


def test_screening_left_early_resumes_when_its_routes_fail(obstacle, monkeypatch):
    """When every polish of a settled screening fails, the starts it left are screened too
    (here every exchange is made to fail: the plan fails, having screened every start)."""
    exchange = planner._exchange

    def failing(*args, **kwargs):
        return replace(exchange(*args, **kwargs), solver_success=False, solver_status="forced")

    monkeypatch.setattr(planner, "_exchange", failing)
    plan = planner.plan_path(obstacle.problem)
    assert not plan.success and plan.status == "plan_failed"
    assert plan.starts["tried"] == plan.starts["candidates"] == obstacle.scenario.planner.starts
