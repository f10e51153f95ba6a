"""Joint estimation of both poses and the intrinsics (vsplan.intrinsics, estimation 'refine').

Oracles: noise-free pixel measurements made here from tests/oracles.py (silhouette moments by
exact column intervals and quadrature, plain perspective division) and this file's own
affine map to pixels; central finite differences of the pixel model; the empirical spread of
the simulator's noisy measurements (noise model and reported std of fx over seeded draws).
"""

import dataclasses
import json

import numpy as np
import pytest

import oracles
from vsplan.cli import main
from vsplan.estimation import estimate_from_pixels, estimate_relative_pose
from vsplan.geometry import Pose, integrate_twist, pose_error, relative
from vsplan.imaging import measure_pixels, pixel_noise_covariance
from vsplan.intrinsics import MIN_INFORMATION_SV, fit_joint, pixel_model
from vsplan.pipeline import believed_scenario, plan_path
from vsplan.scenario import Noise, load_scenario

WRONG = np.array([[1.05, 1.0, 1.05], [1.0, 0.95, 0.95], [1.0, 1.0, 1.0]])  # 5 % on fx fy cx cy


def _scene(name: str, noise: Noise, K_factor=WRONG):
    sc = load_scenario(f"scenarios/{name}.yaml")
    cam = dataclasses.replace(sc.camera, K_estimated=sc.camera.K * K_factor, noise=noise)
    return dataclasses.replace(sc, camera=cam)


def _oracle_pixels(sc, pose: Pose) -> np.ndarray:
    """Exact pixel measurement: oracle moments (normalized) mapped by the true K here."""
    K = sc.camera.K
    A = K[:2, :2]
    out = []
    for e in sc.target.entities:
        c = pose.R.T @ (e.center - pose.t)
        if e.radius > 0:
            m = oracles.silhouette_moments(c, e.radius)
            N = A @ np.array([[m.n20, m.n11], [m.n11, m.n02]]) @ A.T
            out.append([*(A @ [m.xc, m.yc] + K[:2, 2]), N[0, 0], N[0, 1], N[1, 1]])
        else:
            out.append(oracles.project_point_pixel(K, c))
    return np.concatenate(out)


def _k_rel_error(K, K_true) -> float:
    idx = ((0, 0), (1, 1), (0, 2), (1, 2))
    return max(abs(K[i, j] - K_true[i, j]) / K_true[i, j] for i, j in idx)


@pytest.mark.parametrize("name", ["six_spheres", "two_spheres_three_points",
                                  "paper_three_spheres"])
def test_refine_recovers_the_true_K_and_poses_from_exact_images(name, record_error):
    sc = _scene(name, Noise(0.0, 1.0))
    px = [_oracle_pixels(sc, p) for p in (sc.initial, sc.desired)]
    fixed = estimate_from_pixels(sc, *px, intrinsics="fixed")
    est = estimate_from_pixels(sc, *px, intrinsics="refine")
    assert est.intrinsics["refined"], est.intrinsics["reason"]
    assert est.converged, est.reason
    k_err = _k_rel_error(est.K, sc.camera.K)
    true_rel = relative(sc.initial, sc.desired)
    rot, trans = pose_error(true_rel, est.relative)
    scale = np.linalg.norm(true_rel.t)
    for fit, true in ((est.initial, sc.initial), (est.desired, sc.desired)):
        r, t = pose_error(true, fit)
        rot, trans = max(rot, r), max(trans, t)
    record_error("refine, exact images, 5 % wrong K: K (rel)", k_err)
    record_error("refine, exact images: pose rotation (rad)", np.radians(rot))
    record_error("refine, exact images: pose translation (rel)", trans / scale)
    assert k_err < 1e-6
    assert np.radians(rot) < 1e-6 and trans / scale < 1e-6
    # the same images with K kept fixed are off by far more (what refine is for)
    assert pose_error(true_rel, fixed.relative)[0] > 100 * rot


def test_intrinsic_and_pose_jacobians_match_finite_differences(record_error):
    sc = _scene("two_spheres_three_points", Noise(0.0, 1.0))
    k = np.array([410.0, 395.0, 402.0, 297.0, 0.0])
    pose = Pose(sc.desired.R, sc.desired.t + np.array([0.5, -0.3, 0.2]))
    p, Jxi, Jk = pixel_model(sc.target, pose, k)
    worst = 0.0
    for i in range(4):
        h = 1e-3 * k[i]
        kp, km = k.copy(), k.copy()
        kp[i] += h
        km[i] -= h
        fd = (pixel_model(sc.target, pose, kp)[0] - pixel_model(sc.target, pose, km)[0]) / (2 * h)
        worst = max(worst, np.max(np.abs(fd - Jk[:, i])) / np.max(np.abs(Jk)))
    for i in range(6):
        h = 1e-6
        xi = np.zeros(6)
        xi[i] = h
        fd = (pixel_model(sc.target, integrate_twist(pose, xi, 1.0), k)[0]
              - pixel_model(sc.target, integrate_twist(pose, -xi, 1.0), k)[0]) / (2 * h)
        worst = max(worst, np.max(np.abs(fd - Jxi[:, i])) / np.max(np.abs(Jxi[:, i])))
    record_error("pixel model d/dk, d/dtwist vs central FD (rel)", worst)
    assert worst < 1e-6


@pytest.mark.parametrize("case", ["one sphere two points", "spheres near the principal point"])
def test_unobservable_targets_fall_back_to_fixed_with_the_reason(case):
    if case == "one sphere two points":
        sc = _scene("paper_sphere_points_obstacle", Noise(0.5, 1.0))
    else:  # the three spheres seen from 8x as far: small images around the image centre
        sc = _scene("paper_three_spheres", Noise(0.5, 1.0))
        ctr = sc.target.centers.mean(axis=0)
        far = [Pose(p.R, ctr + 8.0 * (p.t - ctr)) for p in (sc.initial, sc.desired)]
        sc = dataclasses.replace(sc, initial=far[0], desired=far[1])
    fixed = estimate_relative_pose(sc, 3, intrinsics="fixed")
    est = estimate_relative_pose(sc, 3, intrinsics="refine")
    info = est.intrinsics
    assert info["refined"] is False
    assert "not observable" in info["reason"]
    assert min(info["singular_values"]) < MIN_INFORMATION_SV
    assert np.array_equal(est.K, sc.camera.K_estimated)
    assert est.rotation_error_deg == fixed.rotation_error_deg  # exactly the fixed estimate
    assert "not observable" in est.summary()


def test_noise_model_matches_the_spread_of_simulated_measurements(record_error):
    sc = _scene("paper_three_spheres", Noise(0.5, 1.0))
    rng = np.random.default_rng(5)
    P = np.array([measure_pixels(sc.target, sc.camera.true, sc.initial, sc.camera.noise, rng)
                  for _ in range(800)])
    model = np.sqrt(np.diag(pixel_noise_covariance(sc.target, P.mean(0), sc.camera.noise)))
    ratio = np.sqrt(np.diag(np.cov(P.T))) / model
    record_error("noise model: |empirical / model std - 1|", np.max(np.abs(ratio - 1)))
    assert np.all(np.abs(ratio - 1) < 0.15), ratio  # 800 draws: ~5 % sampling error


def test_reported_std_of_fx_covers_the_actual_error(record_error):
    sc = _scene("six_spheres", Noise(0.5, 1.0), K_factor=np.array(
        [[1.03, 1.0, 0.98], [1.0, 0.97, 1.02], [1.0, 1.0, 1.0]]))
    rng = np.random.default_rng(2024)
    inside, n = 0, 200
    for _ in range(n):
        views = []
        for pose in (sc.initial, sc.desired):
            p = measure_pixels(sc.target, sc.camera.true, pose, sc.camera.noise, rng)
            views.append((p, pixel_noise_covariance(sc.target, p, sc.camera.noise)))
        fit = fit_joint(sc.target, views, sc.camera.K_estimated, sc.initial, sc.desired)
        assert fit.converged, fit.reason
        inside += abs(fit.K[0, 0] - sc.camera.K[0, 0]) <= 1.96 * fit.std[0]
    record_error("fx outside its reported 95 % interval (fraction of 200)", 1 - inside / n)
    assert inside >= 0.9 * n, f"{inside} of {n} inside the reported 95 % interval of fx"


def test_cli_and_pipeline_use_the_refined_K(tmp_path, capsys):
    sc = _scene("paper_three_spheres", Noise(0.5, 1.0))
    est = estimate_relative_pose(sc, 1, intrinsics="refine")
    assert est.intrinsics["refined"]
    down = believed_scenario(sc, est)
    np.testing.assert_array_equal(down.camera.K_estimated, est.K)
    plan = plan_path(sc, est)
    np.testing.assert_array_equal(plan.problem.K, est.K)  # FOV margins in px of the refined K
    err = est.intrinsics["error_vs_true"]
    assert abs(err["fx"]) < abs(sc.camera.K_estimated[0, 0] - sc.camera.K[0, 0])
    d = est.to_dict()
    assert d["intrinsics"]["K_refined"] == est.K.tolist()
    assert set(d["intrinsics"]["std_px"]) == {"fx", "fy", "cx", "cy"}
    json.dumps(d)
    assert main(["estimate", "scenarios/paper_three_spheres.yaml", "--intrinsics", "refine"]) == 0
    assert "intrinsics: refined" in capsys.readouterr().out
    main(["estimate", "scenarios/paper_sphere_points_obstacle.yaml", "--json"])
    out = json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(c))
    assert out["intrinsics"]["refined"] is False and "not observable" in out["intrinsics"]["reason"]


def test_a_fit_far_worse_than_its_noise_model_falls_back():
    """Noisy images (0.5 px) declared 100x more precise: the whitened residuals are ~100."""
    sc = _scene("six_spheres", Noise(0.5, 1.0))
    rng = np.random.default_rng(8)
    px = [measure_pixels(sc.target, sc.camera.true, p, sc.camera.noise, rng)
          for p in (sc.initial, sc.desired)]
    covs = tuple(pixel_noise_covariance(sc.target, p, sc.camera.noise) * 1e-4 for p in px)
    est = estimate_from_pixels(sc, *px, intrinsics="refine", covariances=covs)
    assert est.intrinsics["refined"] is False
    assert "the model does not fit" in est.intrinsics["reason"]
    assert est.intrinsics["rms_whitened"] > 30
    honest = estimate_from_pixels(sc, *px, intrinsics="refine")
    assert honest.intrinsics["refined"] and honest.intrinsics["rms_whitened"] < 1.5
