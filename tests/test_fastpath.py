"""The simulator's numpy fast path (vsplan.fastpath) held equal to the library's formula path.

docs/design.md §2: a numeric twin of a CasADi formula is allowed for speed only if a test holds the
two equal. Each twin is compared with the function it mirrors on seeded random inputs (and the
special cases: skewed K, points mixed with spheres, tiny rotations, the rng stream after the
draws), then whole closed-loop runs with ``fast=True`` and ``fast=False`` are compared step by
step. The formula path itself is checked against independent oracles in test_servo.py,
test_imaging.py and test_features.py.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from vsplan import fastpath, servo
from vsplan.camera import Camera
from vsplan.geometry import Pose, camera_from_parent, integrate_twist, matrix_from_rotvec
from vsplan.imaging import measure, pixel_error_matrix
from vsplan.planner import plan_scenario
from vsplan.scenario import ControlConfig, Noise, load_scenario
from vsplan.target import Point, Sphere, Target, interaction_from_centers

SCENES = Path(__file__).resolve().parent.parent / "scenarios"
K_TRUE = np.array([[500.0, 0, 400], [0, 500, 300], [0, 0, 1]])
K_SKEW = np.array([[470.0, 3.5, 390], [0, 515, 310], [0, 0, 1]])
K_EST = np.array([[508.0, 1.2, 403], [0, 496, 302], [0, 0, 1]])


def random_target(rng, n_spheres=3, n_points=2) -> Target:
    spheres = []
    while len(spheres) < n_spheres:
        z = rng.uniform(15, 35)
        c = np.array([rng.uniform(-0.35, 0.35) * z, rng.uniform(-0.25, 0.25) * z, z])
        r = rng.uniform(0.5, 3.0)
        if all(np.linalg.norm(c - s.center) > r + s.radius for s in spheres):
            spheres.append(Sphere(c, r))
    points = [Point([rng.uniform(-8, 8), rng.uniform(-6, 6), rng.uniform(15, 35)])
              for _ in range(n_points)]
    return Target(spheres, points)


def random_pose(rng) -> Pose:
    return Pose(matrix_from_rotvec(rng.normal(size=3) * 0.15), rng.normal(size=3))


@pytest.mark.parametrize("counts", [(3, 0), (1, 2), (0, 4), (6, 3)])
def test_interaction_matrix_equals_the_casadi_ad_one(counts, record_error):
    rng = np.random.default_rng(sum(counts))
    worst = 0.0
    for _ in range(20):
        tgt = random_target(rng, *counts)
        C = camera_from_parent(random_pose(rng), tgt.centers)
        ref = interaction_from_centers(tgt, C)
        got = fastpath.interaction_matrix(tgt.radii, len(tgt.spheres), C)
        assert got.shape == ref.shape
        worst = max(worst, np.abs(got - ref).max() / np.abs(ref).max())
    record_error("fastpath: interaction matrix vs CasADi AD (relative)", worst)
    assert worst < 1e-13


@pytest.mark.parametrize("K", [K_TRUE, K_SKEW], ids=["square", "skewed"])
@pytest.mark.parametrize("std", [0.0, 0.5, 2.0])
def test_measurement_equals_imaging_measure_and_draws_the_same_stream(K, std, record_error):
    rng = np.random.default_rng(11)
    worst = 0.0
    for trial in range(12):
        tgt = random_target(rng, int(rng.integers(0, 5)), int(rng.integers(0, 3)))
        if not tgt.entities:
            continue
        pose = random_pose(rng)
        noise = Noise(std, 1.0 if std < 1 else 3.0)
        fast = fastpath.AnalyticMeasurer(tgt, K, K_EST, noise.std_px, noise.clip_px)
        spacing = 1.0 if trial % 2 else 2.5
        fast = replace(fast, boundary_spacing_px=spacing)
        r1, r2 = np.random.default_rng(trial), np.random.default_rng(trial)
        ref = measure(tgt, Camera(K, 800, 600), K_EST, pose, noise, r1, "analytic", spacing)
        got = fast.measure(camera_from_parent(pose, tgt.centers), r2)
        worst = max(worst, np.abs(got - ref).max())
        # Same number of draws in the same order: both streams continue identically.
        assert r1.random() == r2.random()
    record_error("fastpath: analytic measurement vs imaging.measure (normalized)", worst)
    assert worst < 1e-13  # features ~0.5, so ~1e-13 relative at worst


def test_measurement_needs_rng_only_with_noise():
    tgt = random_target(np.random.default_rng(3), 2, 1)
    C = camera_from_parent(Pose.identity(), tgt.centers)
    fastpath.AnalyticMeasurer(tgt, K_TRUE, K_EST).measure(C)  # noise-free: no rng needed
    with pytest.raises(ValueError, match="rng is required"):
        fastpath.AnalyticMeasurer(tgt, K_TRUE, K_EST, 0.5, 1.0).measure(C)
    with pytest.raises(ValueError, match="std_px"):
        fastpath.AnalyticMeasurer(tgt, K_TRUE, K_EST, -1.0, 1.0)


def test_se3_step_equals_integrate_twist(record_error):
    rng = np.random.default_rng(5)
    worst = 0.0
    for k in range(60):
        pose = random_pose(rng)
        twist = rng.normal(size=6) * (10.0 ** -rng.uniform(0, 8) if k % 3 == 0 else 1.0)
        if k == 0:
            twist = np.zeros(6)
        for dt in (0.02, 0.5):
            ref = integrate_twist(pose, twist, dt)
            R, t = fastpath.se3_step(pose.R, pose.t, twist, dt)
            worst = max(worst, np.abs(R - ref.R).max(), np.abs(t - ref.t).max())
    record_error("fastpath: SE(3) step vs geometry.integrate_twist", worst)
    assert worst < 1e-13


@pytest.mark.parametrize("kernel", ["lapack", "numpy"])
def test_weighted_twist_and_pixel_weights_equal_the_formula_path(record_error, kernel,
                                                                 monkeypatch):
    if kernel == "numpy":  # numpy's private gesv kernel absent: np.linalg.solve instead
        monkeypatch.setattr(fastpath, "_SOLVE1", None)
    rng = np.random.default_rng(8)
    tgt = random_target(rng, 3, 2)
    m = tgt.feature_size
    G0 = pixel_error_matrix(tgt, K_EST, np.ones(m))
    rows = np.array([sl.start + 2 for sl, e in zip(tgt.feature_slices(), tgt.entities)
                     if e.feature_size == 3])
    f = np.sqrt(K_EST[0, 0] * K_EST[1, 1])
    worst = 0.0
    for _ in range(30):
        C = camera_from_parent(random_pose(rng), tgt.centers)
        L = interaction_from_centers(tgt, C)
        s, s_ref = rng.normal(size=m) * 0.3, rng.normal(size=m) * 0.3
        s_ref[rows] = rng.uniform(1e-3, 1e-2, rows.size)  # sizes are positive
        G = pixel_error_matrix(tgt, K_EST, s_ref)
        np.testing.assert_allclose(fastpath.pixel_weights(G0, rows, f, s_ref), G, rtol=1e-15)
        ff = rng.normal(size=m) * 0.01
        for ds in (None, ff):
            ref = servo.control_twist(s, s_ref, L, 5.0, ds, G)
            got = fastpath.weighted_twist(s - s_ref, L, G, 5.0, ds)
            worst = max(worst, np.abs(got - ref).max() / np.abs(ref).max())
    record_error(f"fastpath: weighted least-squares twist vs pinv ({kernel}, relative)", worst)
    assert worst < 1e-11


def test_weighted_twist_of_a_singular_interaction_matrix_raises_as_numpy_does():
    """A rank-deficient L (two points seen along one ray: the same rows twice, a twist about
    that ray moves neither): LinAlgError, as np.linalg.solve raises it (the simulator then
    ends the run 'control failed'), not a nan twist."""
    L = np.array([[-1.0, 0, 0, 0, -1, 0], [0, -1, 0, 1, 0, 0]] * 2)
    G = np.eye(4)
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.solve(L.T @ L, L.T @ np.ones(4))
    with pytest.raises(np.linalg.LinAlgError):
        fastpath.weighted_twist(np.ones(4), L, G, 1.0)


# --- whole closed-loop runs: fast path against the formula path -------------------------------

SHORT = ControlConfig(duration=4.0, regulation_time=2.0, desired_frames=1)


def _assert_same_run(a: servo.Execution, b: servo.Execution, record_error, what: str):
    assert (a.steps, a.success, a.settled, a.reason) == (b.steps, b.success, b.settled, b.reason)
    np.testing.assert_array_equal(a.phase, b.phase)
    dev = max(np.abs(a.R - b.R).max(), np.abs(a.tvec - b.tvec).max() / np.abs(a.tvec).max(),
              np.nanmax(np.abs(a.s_meas - b.s_meas)))
    record_error(f"fastpath: closed loop fast vs formula path, {what}", dev)
    assert dev < 1e-10
    np.testing.assert_allclose(a.twist, b.twist, rtol=0, atol=1e-9 * np.abs(a.twist).max())
    assert a.check.min_margin() == pytest.approx(b.check.min_margin(), rel=1e-9, abs=1e-9)


@pytest.fixture(scope="module")
def three_spheres():
    scene = load_scenario(SCENES / "paper_three_spheres.yaml")
    plan = plan_scenario(scene)  # the true poses: no estimation needed for this comparison
    assert plan.success, plan.message
    return scene, plan


@pytest.mark.parametrize("interaction", ["current", "planned"])
def test_tracking_fast_equals_formula_path(three_spheres, interaction, record_error):
    scene, plan = three_spheres
    s_star = servo.desired_features(scene, None, 1, 4)
    runs = [servo.track_plan(scene, plan, s_star, 21, interaction=interaction, control=SHORT,
                             fast=fast) for fast in (True, False)]
    _assert_same_run(*runs, record_error, f"tracking ({interaction})")


def test_planned_table_equals_per_call_features(three_spheres):
    _, plan = three_spheres
    ws = np.array([0.0, 0.013, 0.5, 0.97, 1.0])
    S, DS, C = servo._planned_table(plan.feature_functions, ws)
    for k, w in enumerate(ws):
        np.testing.assert_allclose(S[k], plan.features(w), rtol=1e-15, atol=0)
        np.testing.assert_allclose(DS[k], plan.dfeatures_dw(w), rtol=1e-15, atol=0)
        np.testing.assert_allclose(C[k], plan.centers_cam(w), rtol=1e-15, atol=0)


def test_baseline_fast_equals_formula_path_with_points(record_error):
    """The obstacle scene mixes a sphere and points; plain IBVS needs no plan."""
    scene = load_scenario(SCENES / "paper_sphere_points_obstacle.yaml")
    s_star = servo.desired_features(scene, None, 1, 2)
    depths = camera_from_parent(scene.desired, scene.target.centers)[:, 2]
    runs = [servo.plain_ibvs(scene, s_star, depths, 3, control=SHORT, fast=fast)
            for fast in (True, False)]
    _assert_same_run(*runs, record_error, "baseline with points")


def test_features_lost_fast_equals_formula_path():
    """A run pushed out of the image stops at the same step with the same reason."""
    scene = load_scenario(SCENES / "paper_three_spheres.yaml")
    s_star = servo.desired_features(scene, None, 1, 1)
    far = s_star.copy()
    far[0::3] += 2.0  # a goal far to the right: the spheres leave the image on the way
    depths = camera_from_parent(scene.desired, scene.target.centers)[:, 2]
    runs = [servo.plain_ibvs(scene, far, depths, 3, control=SHORT, fast=fast) for fast in (True, False)]
    a, b = runs
    assert a.lost is not None and a.lost == b.lost
    assert (a.steps, a.reason) == (b.steps, b.reason)
