"""Virtual visual servoing pose estimation (vsplan.estimation) against the known truth.

Oracles: the true poses of simulated scenes (paper §4.1/§4.2 as in docs/design.md §6, and random
scenes), docs/math.md §8 (F* in F° is {R°^T, -R°^T t°} when F* is the world frame), finite
differences of the SO(3) log for the rotation-vector rate matrix, Kabsch on exact data.
"""

import dataclasses
import json

import numpy as np
import pytest

from vsplan import features
from vsplan.camera import frustum_planes
from vsplan.estimation import (
    _model,
    closed_form_candidates,
    estimate_relative_pose,
    fit_view,
    rigid_from_correspondences,
    rotvec_rate_matrix,
    sphere_center_from_feature,
)
from vsplan.geometry import (
    Pose,
    camera_from_parent,
    integrate_twist,
    invert,
    matrix_from_rotvec,
    pose_error,
    rotvec_from_matrix,
    skew,
)
from vsplan.imaging import measure_scenario
from vsplan.scenario import CameraSpec, EstimationConfig, Noise, Scenario
from vsplan.target import Point, Sphere, Target, features_at, interaction_at

NOISE = Noise(0.5, 1.0)  # the paper's "within (-1, 1) px" (docs/design.md §6)
NO_NOISE = Noise(0.0, 1.0)
TIGHT = EstimationConfig(tol_px=1e-9)


def paper_41(noise=NOISE, exact_K=False, **kw):
    K = np.array([[500.0, 0, 400], [0, 500, 300], [0, 0, 1]])
    Ke = K if exact_K else np.array([[508.0, 0, 403], [0, 496, 302], [0, 0, 1]])
    return Scenario(
        "paper-4.1", CameraSpec(K, Ke, 800, 600, noise),
        Pose.from_rotvec([np.pi / 12, np.pi / 4, -np.pi / 6], [-35, 10, 10]), Pose.identity(),
        Target([Sphere([0, 0, 20], 3)], [Point([6, 4, 20]), Point([-5, -6, 22])]), **kw)


def paper_42(noise=NOISE, exact_K=False, **kw):
    K = np.array([[400.0, 0, 400], [0, 400, 300], [0, 0, 1]])
    Ke = K if exact_K else np.array([[410.0, 0, 405], [0, 380, 305], [0, 0, 1]])
    return Scenario(
        "paper-4.2", CameraSpec(K, Ke, 800, 600, noise),
        Pose.from_rotvec([0, np.pi / 3, -np.pi / 6], [-20, 7, 18]), Pose.identity(),
        Target([Sphere([-10, 2, 20], 2), Sphere([-6, 3, 25], 2), Sphere([5, 5, 20], 2)]), **kw)


PAPER = [paper_41, paper_42]


def _visible(target, pose, K, margin=10):
    N = frustum_planes(K, 800, 600, margin)
    return bool(np.all(camera_from_parent(pose, target.centers) @ N.T >= target.radii[:, None]))


def random_scene(rng, n_spheres, n_points, noise=NO_NOISE, max_angle=1.0, **kw):
    """Target in front of F* = identity, F° orbiting the target by 0.2..max_angle rad."""
    K = np.array([[500.0, 0, 400], [0, 500, 300], [0, 0, 1]])
    while True:
        spheres = []
        while len(spheres) < n_spheres:
            c = np.array([rng.uniform(-8, 8), rng.uniform(-6, 6), rng.uniform(18, 30)])
            r = rng.uniform(1.0, 3.0)
            if all(np.linalg.norm(c - s.center) > r + s.radius + 1 for s in spheres):
                spheres.append(Sphere(c, r))
        points = [Point([rng.uniform(-8, 8), rng.uniform(-6, 6), rng.uniform(18, 30)])
                  for _ in range(n_points)]
        target = Target(spheres, points)
        if not _visible(target, Pose.identity(), K):
            continue
        ctr = target.centers.mean(axis=0)
        for _ in range(50):
            axis = rng.normal(size=3)
            R = matrix_from_rotvec(rng.uniform(0.2, max_angle) * axis / np.linalg.norm(axis))
            initial = Pose(R, ctr - rng.uniform(0.8, 1.3) * (R @ ctr))
            if _visible(target, initial, K):
                return Scenario("random", CameraSpec(K, K, 800, 600, noise), initial,
                                Pose.identity(), target, **kw)


def true_relative(sc):
    return Pose(sc.initial.R.T @ sc.desired.R, sc.initial.R.T @ (sc.desired.t - sc.initial.t))


# --- building blocks -----------------------------------------------------------------------------

def test_rotvec_rate_matrix_is_the_log_derivative():
    """d/de log(exp(r) exp(e w)) at e = 0 equals M(r) w for the corrected M (docs/math.md §5)."""
    rng = np.random.default_rng(0)
    h = 1e-6
    for _ in range(30):
        r = rng.normal(size=3)
        r *= rng.uniform(0.05, 2.8) / np.linalg.norm(r)
        w = rng.normal(size=3)
        R = matrix_from_rotvec(r)
        fd = (rotvec_from_matrix(R @ matrix_from_rotvec(h * w))
              - rotvec_from_matrix(R @ matrix_from_rotvec(-h * w))) / (2 * h)
        assert np.allclose(rotvec_rate_matrix(r) @ w, fd, atol=1e-7 * np.linalg.norm(w))
        if np.linalg.norm(r) > 1.0:  # the printed M is visibly wrong at such angles
            err = np.linalg.norm(rotvec_rate_matrix(r, printed=True) @ w - fd)
            assert err > 0.01 * np.linalg.norm(fd)
    assert np.array_equal(rotvec_rate_matrix(np.zeros(3)), np.eye(3))
    for rho in (1e-5, 1e-4 * (1 + 1e-9)):  # the series branch and the closed form near it
        r = rho * np.array([0.6, -0.8, 0.0])
        expected = np.eye(3) + 0.5 * skew(r) + (skew(r) @ skew(r)) / 12.0
        assert np.allclose(rotvec_rate_matrix(r), expected, atol=1e-14)


def test_sphere_center_from_feature_inverts_the_projection():
    rng = np.random.default_rng(1)
    for _ in range(200):
        z = rng.uniform(3, 60)
        c = np.array([rng.uniform(-1, 1) * z, rng.uniform(-1, 1) * z, z])
        r = rng.uniform(0.1, 0.9) * z
        got = sphere_center_from_feature(features.sphere_feature(c, r), r)
        assert np.allclose(got, c, rtol=1e-9, atol=1e-9 * z)
    with pytest.raises(ValueError, match="s3 > 0"):
        sphere_center_from_feature([0, 0, -1], 1.0)


def test_rigid_from_correspondences_recovers_pose():
    rng = np.random.default_rng(2)
    for _ in range(20):
        pose = Pose(matrix_from_rotvec(rng.normal(size=3)), rng.normal(size=3) * 10)
        world = rng.normal(size=(4, 3)) * 5
        cam = camera_from_parent(pose, world)
        got = rigid_from_correspondences(cam, world)
        assert max(pose_error(got, pose)) < 1e-9


def test_closed_form_candidates_contain_the_true_pose():
    rng = np.random.default_rng(3)
    for ns, npnt in [(3, 0), (1, 2), (2, 3)]:
        sc = random_scene(rng, ns, npnt)
        s = features_at(sc.target, sc.initial)
        cands = closed_form_candidates(sc.target, s)
        assert min(max(pose_error(c, sc.initial)) for c in cands) < 1e-8
    assert closed_form_candidates(Target(points=[Point([0, 0, 5])] * 4), np.zeros(8)) == []


def test_stacked_model_equals_target_features_and_interaction():
    sc = paper_41()
    for pose in (sc.initial, sc.desired):
        s, L = _model(sc.target, pose)
        assert np.allclose(s, features_at(sc.target, pose), atol=1e-15)
        assert np.allclose(L, interaction_at(sc.target, pose), atol=1e-12)
    assert _model(sc.target, Pose(matrix_from_rotvec([0, np.pi, 0]), [0, 0, 0])) is None


# --- noise-free recovery -------------------------------------------------------------------------

@pytest.mark.parametrize("make", PAPER)
@pytest.mark.parametrize("method", ["se3", "rotvec"])
def test_noise_free_exact_K_recovers_paper_scene(make, method):
    sc = make(noise=NO_NOISE, exact_K=True, estimation=TIGHT)
    est = estimate_relative_pose(sc, 0, method=method)
    assert est.converged, est.reason
    assert est.rotation_error_deg < 1e-6 and est.translation_error < 1e-6
    # docs/math.md §8: with F* the world frame, F* in F° is {R°^T, -R°^T t°}
    rel = invert(sc.initial)
    assert np.allclose(est.relative.R, rel.R, atol=1e-8) and np.allclose(est.relative.t, rel.t, atol=1e-6)
    assert est.residual_px < 1e-9


@pytest.mark.parametrize("layout", [(3, 0), (4, 0), (1, 2), (3, 2), (1, 3)])
def test_noise_free_exact_K_recovers_random_scenes(layout):
    rng = np.random.default_rng(10 + layout[0] * 7 + layout[1])
    for _ in range(6):
        sc = random_scene(rng, *layout, max_angle=1.3, estimation=TIGHT)
        est = estimate_relative_pose(sc, 0)
        assert est.converged, est.reason
        assert est.rotation_error_deg < 1e-6 and est.translation_error < 1e-6, est.reason


def test_local_minimum_is_reported_and_the_closed_form_start_recovers():
    """Seeds found by search: from the F* estimate the F° fit stops at a wrong pose."""
    for seed, layout in [(99, (3, 0)), (15, (1, 2))]:
        sc = random_scene(np.random.default_rng(seed), *layout, max_angle=1.5)
        plain = estimate_relative_pose(sc, 0, restart=False, intrinsics="fixed")
        assert not plain.converged and "local minimum" in plain.fit_initial.reason
        assert plain.rotation_error_deg > 30  # a wrong pose, flagged as such
        # the joint fit started there either escapes to the true pose or fails too
        joint = estimate_relative_pose(sc, 0, restart=False, intrinsics="refine")
        assert not joint.converged or joint.rotation_error_deg < 1e-6, joint.reason
        robust = estimate_relative_pose(sc, 0)
        assert robust.converged and robust.rotation_error_deg < 1e-6
        assert robust.fit_initial.start.startswith("closed form")


# --- noise and calibration error -----------------------------------------------------------------

# Worst errors of the relative pose measured over seeds 0..49 (analytic; rendered: 0..49 too):
#   paper 4.1: rotation 4.06 deg, translation 1.56 mm (rendered 5.61 deg, 1.80 mm)
#   paper 4.2: rotation 2.12 deg, translation 0.98 mm (rendered 2.38 deg, 1.06 mm)
# Asserted with a safety factor of 1.5 on fewer seeds.
BOUNDS = {
    ("paper-4.1", "analytic"): (4.06, 1.56),
    ("paper-4.1", "rendered"): (5.61, 1.80),
    ("paper-4.2", "analytic"): (2.12, 0.98),
    ("paper-4.2", "rendered"): (2.38, 1.06),
}


@pytest.mark.parametrize("make", PAPER)
@pytest.mark.parametrize("model", ["analytic", "rendered"])
def test_noise_and_calibration_errors_are_bounded(make, model):
    sc = make()
    rot_bound, trans_bound = BOUNDS[sc.name, model]
    errs = []
    for seed in range(20 if model == "analytic" else 8):
        est = estimate_relative_pose(sc, seed, measurement=model)
        assert est.converged, est.reason
        errs.append((est.rotation_error_deg, est.translation_error))
    errs = np.array(errs)
    assert np.all(errs[:, 0] < 1.5 * rot_bound) and np.all(errs[:, 1] < 1.5 * trans_bound)
    assert np.all(errs > 0.0)  # noise and calibration error do act


def test_calibration_error_alone():
    """Noise-free images, K_estimated != K: with K fixed a deterministic bias (measured,
    +-20 %); refine removes it (exact images determine K even for 4.1's sphere + 2 points)."""
    for make, rot, trans in [(paper_41, 0.384, 0.432), (paper_42, 0.837, 0.456)]:
        est = estimate_relative_pose(make(noise=NO_NOISE), 0, intrinsics="fixed")
        assert est.converged, est.reason
        assert est.rotation_error_deg == pytest.approx(rot, rel=0.2)
        assert est.translation_error == pytest.approx(trans, rel=0.2)
        refined = estimate_relative_pose(make(noise=NO_NOISE), 0, intrinsics="refine")
        assert refined.converged and refined.intrinsics["refined"], refined.intrinsics["reason"]
        assert refined.rotation_error_deg < 1e-6 and refined.translation_error < 1e-6


def test_update_rules_converge_to_the_same_pose():
    for make in PAPER:
        for seed in range(3):
            a = estimate_relative_pose(make(), seed, method="se3")
            b = estimate_relative_pose(make(), seed, method="rotvec")
            assert a.converged and b.converged
            rot, trans = pose_error(a.relative, b.relative)
            assert rot < 1e-5 and trans < 1e-5


@pytest.mark.parametrize("make", PAPER)
def test_printed_M_converges_only_linearly(make):
    """Near the solution one step of the corrected rules contracts the error by ~d (quadratic
    convergence); with the paper's printed M (docs/math.md §5) the contraction stays ~0.03-0.08
    whatever d, because r + M w is then not a first-order retraction."""
    sc = make(noise=NO_NOISE, exact_K=True)
    s = measure_scenario(sc, sc.initial, None)
    Ke = sc.camera.K_estimated
    one = EstimationConfig(max_iter=1, damping=0.0)
    ratios = {}
    for d in (1e-2, 1e-3):
        start = integrate_twist(sc.initial, np.r_[d, -d, d, d, d, -d], 1.0)
        e0 = pose_error(start, sc.initial)[0]
        for m in ("se3", "rotvec", "rotvec_printed"):
            fit = fit_view(sc.target, s, Ke, start, one, method=m)
            ratios[m, d] = pose_error(fit.pose, sc.initial)[0] / e0
    for m in ("se3", "rotvec"):
        assert ratios[m, 1e-3] < 2e-3 and ratios[m, 1e-3] < 0.2 * ratios[m, 1e-2]
    assert ratios["rotvec_printed", 1e-3] > 1e-2
    assert ratios["rotvec_printed", 1e-3] > 0.5 * ratios["rotvec_printed", 1e-2]
    # from the paper's start (F* estimate) it still reaches the same pose, in more iterations
    sc = make(noise=NO_NOISE, exact_K=True)
    good = estimate_relative_pose(sc, 0, method="rotvec", restart=False)
    bad = estimate_relative_pose(sc, 0, method="rotvec_printed", restart=False)
    assert bad.converged and max(pose_error(good.relative, bad.relative)) < 1e-5
    assert bad.iterations["initial"] > good.iterations["initial"]


# --- failures are reported, not returned as poses ------------------------------------------------

def test_failures_are_reported():
    sc = paper_42(noise=NO_NOISE, exact_K=True)
    s = measure_scenario(sc, sc.initial, None)
    Ke = sc.camera.K_estimated
    behind = Pose(matrix_from_rotvec([0, np.pi, 0]), [0, 0, 0])
    fit = fit_view(sc.target, s, Ke, behind)
    assert not fit.converged and "start pose" in fit.reason
    fit = fit_view(sc.target, s, Ke, sc.desired, EstimationConfig(max_iter=2))
    assert not fit.converged and "iteration limit" in fit.reason and fit.iterations == 2
    # features no pose can produce (a sphere image twice too large): a local minimum
    bad = s.copy()
    bad[2] *= 4.0
    fit = fit_view(sc.target, bad, Ke, sc.initial, accept_px=3.0)
    assert not fit.converged and "local minimum" in fit.reason and fit.residual_px > 3.0
    with pytest.raises(ValueError, match="shape"):
        fit_view(sc.target, s[:-1], Ke, sc.initial)
    with pytest.raises(ValueError, match="method"):
        fit_view(sc.target, s, Ke, sc.initial, method="euler")
    # damping 0 (allowed by the schema) must not loop forever
    fit = fit_view(sc.target, s, Ke, sc.desired, EstimationConfig(damping=0.0))
    assert fit.converged


def test_ambiguous_pose_is_reported():
    """Paper 4.1 (1 sphere + 2 points): a second pose ~90 deg away fits F* to ~2-3 px."""
    sc = paper_41()
    est = estimate_relative_pose(sc, 0)
    assert est.converged
    alt = est.fit_desired.alternatives
    assert alt and 60 < alt[0]["rotation_deg"] < 120 and alt[0]["residual_px"] > 1.5
    strict = estimate_relative_pose(sc, 0, ambiguity_px=5.0)
    assert not strict.converged and "ambiguous" in strict.reason


def test_result_dict_is_json_and_consistent():
    sc = paper_42()
    est = estimate_relative_pose(sc, 3)
    d = json.loads(json.dumps(est.to_dict()))
    for key in ("converged", "iterations", "rotation_error_deg", "translation_error", "R", "t"):
        assert key in d
    assert np.allclose(d["R"], est.relative.R) and np.allclose(d["t"], est.relative.t)
    rel = Pose(est.initial.R.T @ est.desired.R, est.initial.R.T @ (est.desired.t - est.initial.t))
    assert max(pose_error(rel, est.relative)) < 1e-9
    assert max(pose_error(true_relative(sc), est.relative)) == pytest.approx(
        max(est.rotation_error_deg, est.translation_error))
    # the same seed gives the same estimate
    again = estimate_relative_pose(sc, 3)
    assert np.array_equal(again.relative.R, est.relative.R)
    assert np.array_equal(again.s_initial, est.s_initial)


# --- command line --------------------------------------------------------------------------------

def test_cli_estimate(tmp_path, capsys):
    from vsplan.cli import main
    from vsplan.scenario import scenario_to_dict, scenario_yaml

    path = tmp_path / "three.yaml"
    path.write_text(scenario_yaml(scenario_to_dict(paper_42())))
    assert main(["estimate", str(path)]) == 0
    out = capsys.readouterr().out
    assert "converged" in out and "error vs truth: rotation" in out
    assert main(["estimate", str(path), "--json", "--seed", "4", "--method", "rotvec"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["converged"] and d["method"] == "rotvec" and d["rotation_error_deg"] < 3.2
    # an impossible acceptance threshold: reported as not converged, exit 1
    assert main(["estimate", str(path), "--accept-px", "1e-3"]) == 1
    assert "NOT converged" in capsys.readouterr().out
    assert main(["estimate", str(tmp_path / "missing.yaml")]) == 2
    assert "cannot read" in capsys.readouterr().err
