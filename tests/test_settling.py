"""The settling verdict of the servo against the true final pose (issue #18).

A regulated camera is `settled` when every feature's windowed mean error has stayed under its
noise floor for three loop time constants (servo.settle_test). The verdict is held against the
true pose, computed here independently (scipy rotations, plain norms): on generated scenes with
3-24 spheres and 0-4 points, no run that settled ends outside 0.5 % (of the distance travelled)
/ 0.5 deg of F*, and no run that did not settle had reached F* and stopped moving there.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vsplan import pipeline, servo
from vsplan.generate import generate_data, generate_scenario
from vsplan.geometry import camera_from_parent
from vsplan.scenario import ScenarioError, scenario_from_dict

POSE_TOL_PCT, POSE_TOL_DEG = 0.5, 0.5
STOPPED_DEG, STOPPED_PCT = 0.05, 0.05  # drift of the mean pose between the last two seconds


def _grid_scene(n_spheres: int, n_points: int, seed: int):
    """n_spheres (13-24) on a jittered 3-D grid around (0, 0, 22) seen from F* = identity, and
    F° turned 15-35 deg about the target's centroid (vsplan.generate stops at 12 entities)."""
    rng = np.random.default_rng([n_spheres, n_points, seed])
    base = generate_data(3, 0, 0, seed)
    for _ in range(200):
        cells = rng.permutation(36)[:n_spheres + n_points]
        xy = np.array([divmod(int(c), 6) for c in cells], dtype=float)
        centres = np.column_stack([(xy[:, 0] - 2.5) * 3.2 + rng.uniform(-0.4, 0.4, xy.shape[0]),
                                   (xy[:, 1] - 2.5) * 2.4 + rng.uniform(-0.3, 0.3, xy.shape[0]),
                                   22.0 + rng.uniform(-3.0, 3.0, xy.shape[0])])
        axis = np.array([*rng.normal(size=2), 0.0])
        turn = Rotation.from_rotvec(np.radians(rng.uniform(15, 35)) * axis / np.linalg.norm(axis))
        centroid = centres.mean(axis=0)
        t0 = centroid - turn.apply(centroid)  # the camera turned about the centroid
        data = dict(base, name=f"grid-{n_spheres}s-{n_points}p-seed{seed}")
        data["poses"] = {"initial": {"rotvec": turn.as_rotvec().tolist(), "t": t0.tolist()},
                         "desired": {"rotvec": [0.0, 0.0, 0.0], "t": [0.0, 0.0, 0.0]}}
        data["target"] = {
            "spheres": [{"center": c.tolist(), "radius": 0.7} for c in centres[:n_spheres]],
            "points": [c.tolist() for c in centres[n_spheres:]]}
        try:
            return scenario_from_dict(data)
        except ScenarioError:
            continue
    raise AssertionError(f"no valid grid scene with {n_spheres} spheres")


def _scenes():
    rng = np.random.default_rng(2026)
    out = []
    while len(out) < 30:  # vsplan generate: 3-12 entities
        n_ent = int(rng.integers(3, 13))
        n_pts = int(rng.integers(0, min(4, n_ent - 3) + 1))
        try:
            out.append(generate_scenario(n_ent - n_pts, n_pts, 0, int(rng.integers(10**6))))
        except ValueError:
            continue
    for k in range(12):  # 13-24 spheres
        out.append(_grid_scene(13 + k, k % 5, 100 + k))
    return out


def _true_pose_error(sc, R, t):
    """(deg, % of the distance travelled) of a true world pose from F*, by scipy."""
    deg = np.degrees(Rotation.from_matrix(R.T @ sc.desired.R).magnitude())
    travel = np.linalg.norm(sc.initial.t - sc.desired.t)
    return deg, 100.0 * np.linalg.norm(t - sc.desired.t) / travel


def _drift(sc, ex):
    """(deg, %) between the mean true pose of the last second and of the second before it."""
    n = int(round(1.0 / sc.control.dt))
    if ex.steps < 2 * n:
        return np.inf, np.inf
    a = Rotation.from_matrix(ex.R[-n:]).mean()
    b = Rotation.from_matrix(ex.R[-2 * n:-n]).mean()
    travel = np.linalg.norm(sc.initial.t - sc.desired.t)
    move = np.linalg.norm(ex.tvec[-n:].mean(axis=0) - ex.tvec[-2 * n:-n].mean(axis=0))
    return np.degrees((a.inv() * b).magnitude()), 100.0 * move / travel


def test_settled_iff_at_rest_at_the_goal(record_error):
    """The tracking's final regulation (noise-weighted law, gain control.regulation_gain, s*
    as pipeline.goal averages it, noise 0.5 px), run from F° on 42 scenes: the verdict agrees
    with the true final pose."""
    counts = {"settled_within": 0, "false_success": 0, "false_failure": 0, "other_failure": 0}
    for sc in _scenes():
        cfg = dataclasses.replace(sc.control, lambda1=sc.control.regulation_gain)
        rng = np.random.default_rng(sc.seed)
        goal = servo.desired_image(sc, None, cfg.desired_frames, rng,
                                   estimate=(sc.initial, sc.desired))
        depths = camera_from_parent(sc.desired, sc.target.centers)[:, 2]
        ex = servo.plain_ibvs(sc, goal, depths, rng, control=cfg, noise_weighted=True)
        deg, pct = _true_pose_error(sc, ex.R[-1], ex.tvec[-1])
        within = deg <= POSE_TOL_DEG and pct <= POSE_TOL_PCT
        if ex.settled:
            counts["settled_within" if within else "false_success"] += 1
            record_error("settling: settled runs, worst final rotation (deg)", deg)
            record_error("settling: settled runs, worst final translation (% of travel)", pct)
        else:
            d_deg, d_pct = _drift(sc, ex)
            stopped = d_deg < STOPPED_DEG and d_pct < STOPPED_PCT
            counts["false_failure" if within and stopped else "other_failure"] += 1
        assert not (ex.settled and not within), (
            f"{sc.name}: settled {deg:.3f} deg / {pct:.3f} % from F*: {ex.reason}")
        assert ex.settled or not (within and stopped), (
            f"{sc.name}: at rest {deg:.3f} deg / {pct:.3f} % from F* but not settled: {ex.reason}")
    assert counts["settled_within"] >= 38, counts  # the verdict is not 'never settled'
    for k, v in counts.items():
        record_error(f"settling: runs {k} (of 42)", v)


def test_settle_floor_follows_the_noise_model():
    """Floors: zero noise -> tol_px; they scale with the noise std and shrink as s* averages
    more frames, towards the part the window and the loop jitter keep."""
    zero = servo.settle_test(np.zeros(9), 25, 0.02, 1.0, 0.15)
    assert np.all(zero.floor_px == 0.15) and zero.hold_steps == 150  # 3 time constants of 1 s
    low = servo.settle_test(np.full(9, 1e-3), 25, 0.02, 1.0, 0.15)  # tol_px is no lower bound
    assert np.all(low.floor_px < 0.01)
    a = servo.settle_test(np.full(9, 0.5), 25, 0.02, 1.0, 1e-9)
    b = servo.settle_test(np.full(9, 1.0), 25, 0.02, 1.0, 1e-9)
    np.testing.assert_allclose(b.floor_px, 2 * a.floor_px, rtol=1e-12)
    many = servo.settle_test(np.full(9, 0.5), 10**9, 0.02, 1.0, 1e-9)
    # z for p = 1 % over 9 features, times the window (1/50) and jitter (0.01) terms alone.
    z = 3.2608  # Phi^-1(1 - 0.01 / 18), tables
    assert many.floor_px[0] == pytest.approx(z * 0.5 * np.sqrt(1 / 50 + 0.01), rel=1e-4)


def test_clipped_noise_std_closed_form_vs_sampling():
    """imaging.clipped_normal_std against 2e6 clipped draws (std 0.5, clips 0.25-3)."""
    from vsplan.imaging import clipped_normal_std
    from vsplan.scenario import Noise

    rng = np.random.default_rng(5)
    x = rng.normal(0.0, 0.5, 2_000_000)
    for clip in (0.25, 0.5, 1.0, 3.0):
        sample = np.clip(x, -clip, clip).std()
        assert clipped_normal_std(Noise(0.5, clip)) == pytest.approx(sample, rel=2e-3)
    assert clipped_normal_std(Noise(0.0, 1.0)) == 0.0


def test_twelve_spheres_converged_camera_is_a_success(tmp_path):
    """The issue's scene: `vsplan generate --spheres 12 --points 0 --obstacles 0 --seed 11`
    ended 0.16 % / 0.05 deg from F* but was reported tracking_failed (0.268 px >= 0.15 px)."""
    sc = generate_scenario(12, 0, 0, 11)
    res = pipeline.solve(sc, progress=None)
    assert res.status == "success", res.reason
    deg, pct = _true_pose_error(sc, res.tracking.R[-1], res.tracking.tvec[-1])
    assert deg <= POSE_TOL_DEG and pct <= POSE_TOL_PCT
    settle = res.tracking.to_dict()["options"]["settle"]
    assert settle["floor_px_max"] > 0.15 and "noise floor" in res.tracking.reason


def test_pure_rotation_reports_error_relative_to_target_distance():
    """Initial and desired centres coincide: the relative error is of the target's distance."""
    sc = generate_scenario(4, 0, 0, 3)
    sc = dataclasses.replace(sc, initial=dataclasses.replace(sc.initial, t=sc.desired.t.copy()))
    goal = servo.desired_image(sc, None, 10, 1)
    depths = camera_from_parent(sc.desired, sc.target.centers)[:, 2]
    ex = servo.plain_ibvs(sc, goal, depths, 2)
    rel, basis = ex.relative_translation_error()
    assert basis == "target distance" and np.isfinite(rel)
    dist = np.linalg.norm(sc.target.centers.mean(axis=0) - sc.desired.t)
    assert rel == pytest.approx(np.linalg.norm(ex.tvec[-1] - sc.desired.t) / dist, rel=1e-12)
    assert "nan" not in pipeline._run_line(ex)


def test_a_one_image_goal_settles_when_the_camera_is_at_rest_there(record_error):
    """A bare s* (m,) is one image (Estimate.s_desired, desired_features): its floors carry one
    image's noise. They took it for control.desired_frames images before, ~5x too low: the
    180 deg fly-around, at rest for every seed, settled for 6 of 12. Held against the true
    pose: a settled run ends within 5 sigma of the pose one image fixes (servo.goal_pose_std,
    plain arithmetic on the interaction matrix), and no run at rest there fails to settle."""
    from vsplan.imaging import clipped_normal_std

    counts = {"settled": 0, "false_success": 0, "false_failure": 0, "other": 0}
    for sc in _scenes()[:14]:
        cfg = dataclasses.replace(sc.control, lambda1=sc.control.regulation_gain)
        rng = np.random.default_rng(sc.seed)
        s_star = servo.desired_features(sc, None, 1, rng)
        depths = camera_from_parent(sc.desired, sc.target.centers)[:, 2]
        ex = servo.plain_ibvs(sc, s_star, depths, rng, control=cfg, noise_weighted=True)
        sigma = np.full(s_star.size, clipped_normal_std(sc.camera.noise))
        sd_t, sd_r = servo.goal_pose_std(sc, sc.desired, s_star, sigma)
        deg, pct = _true_pose_error(sc, ex.R[-1], ex.tvec[-1])
        travel = np.linalg.norm(sc.initial.t - sc.desired.t)
        within = deg <= 5 * sd_r + POSE_TOL_DEG and pct <= 100 * 5 * sd_t / travel + POSE_TOL_PCT
        d_deg, d_pct = _drift(sc, ex)
        stopped = d_deg < STOPPED_DEG and d_pct < STOPPED_PCT
        if ex.settled:
            counts["settled" if within else "false_success"] += 1
        else:
            counts["false_failure" if within and stopped else "other"] += 1
        assert not (ex.settled and not within), f"{sc.name}: settled {deg:.3f} deg / {pct:.3f} %"
        assert ex.settled or not (within and stopped), (
            f"{sc.name}: at rest {deg:.3f} deg / {pct:.3f} % from F* but not settled: {ex.reason}")
    assert counts["settled"] >= 12, counts
    for k, v in counts.items():
        record_error(f"settling, one-image goal: runs {k} (of 14)", v)


def _oracle_image(sc, R, t) -> np.ndarray:
    """Normalized features of sc.target seen from the world pose (R, t): quadrature moments of
    each sphere's silhouette (tests/oracles.py), perspective division for points."""
    from oracles import silhouette_moments

    C = (sc.target.centers - t) @ R
    return np.concatenate([silhouette_moments(c, e.radius).feature() if e.radius > 0
                           else c[:2] / c[2] for c, e in zip(C, sc.target.entities)])


def _pixel_units(sc, s) -> np.ndarray:
    """(m, m) feature errors -> pixels, from the definition (docs/design.md §9): K[:2, :2] of
    K_estimated on centroids and points, f d(sqrt s3) = f ds3 / (2 sqrt s3) on a sphere's size,
    f = sqrt(fx fy)."""
    K = sc.camera.K_estimated
    W, i = np.zeros((s.size, s.size)), 0
    for e in sc.target.entities:
        W[i:i + 2, i:i + 2] = K[:2, :2]
        if e.radius > 0:
            W[i + 2, i + 2] = np.sqrt(K[0, 0] * K[1, 1]) / (2.0 * np.sqrt(s[i + 2]))
        i += 3 if e.radius > 0 else 2
    return W


@pytest.mark.parametrize("file", ["paper_sphere_points_obstacle.yaml", "paper_three_spheres.yaml"])
def test_goal_pose_std_is_the_spread_of_a_one_image_pose_fit(file, record_error):
    """servo.goal_pose_std (the weighted least-squares covariance of the pose from one image)
    against a Monte Carlo of that estimator, independent of servo and of the interaction
    matrix: 2000 images at a pose (the scene's F°) with Gaussian pixel noise of a different
    std on every row, each fitted by Gauss-Newton on the oracle image model (its Jacobian over
    the 6 pose parameters by central differences at the true pose, rows weighted by 1 / std);
    the mean squared translation and rotation errors of the fits match the predicted 1-sigma
    squared within 5 standard errors (2.4-2.7 % each here; the prediction with one std, their
    RMS, on every row is 12-44 standard errors off)."""
    from pathlib import Path

    from vsplan.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenarios" / file)
    pose = sc.initial
    s0 = _oracle_image(sc, pose.R, pose.t)
    rng = np.random.default_rng(11)
    std = rng.uniform(0.2, 0.9, s0.size)  # px, per row: the weights matter
    W = _pixel_units(sc, s0)
    G = W / std[:, None]  # whitened residual rows
    sd_t, sd_r = servo.goal_pose_std(sc, pose, s0, std)

    def image(x):  # at the pose moved by x: translation (world), rotation vector (camera frame)
        return _oracle_image(sc, pose.R @ Rotation.from_rotvec(x[3:]).as_matrix(), pose.t + x[:3])

    h = 1e-6 * np.linalg.norm(pose.t - sc.target.centers.mean(0)) * np.array([1, 1, 1, 1e-2, 1e-2, 1e-2])
    J = np.column_stack([G @ (image(e) - image(-e)) / (2 * e[j]) for j, e in enumerate(np.diag(h))])
    t_err, r_err = [], []
    for _ in range(2000):
        s_img = s0 + np.linalg.solve(W, std * rng.normal(size=s0.size))
        x = np.zeros(6)
        for _ in range(4):  # the exact residual, the Jacobian of the true pose: the linearised fit
            x = x - np.linalg.lstsq(J, G @ (image(x) - s_img), rcond=None)[0]
        t_err.append(np.sum(x[:3] ** 2))
        r_err.append(np.degrees(np.linalg.norm(x[3:])) ** 2)
    for name, sq, pred in (("translation", np.array(t_err), sd_t), ("rotation", np.array(r_err), sd_r)):
        se = sq.std(ddof=1) / np.sqrt(sq.size)  # standard error of the mean square
        record_error(f"goal_pose_std vs Monte Carlo {name}, {file} (standard errors)",
                     abs(sq.mean() - pred ** 2) / se)
        assert abs(sq.mean() - pred ** 2) < 5 * se, (name, np.sqrt(sq.mean()), pred)
