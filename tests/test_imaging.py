"""Measurement models of vsplan.imaging against independent oracles.

Oracles: the limb circle of the sphere projected point by point and fitted by a conic (for the
analytic model with calibration error and skew), per-pixel ray casting (for the rendered
model), polygon closed forms, and the clipped-normal distribution.
"""

import numpy as np
import pytest
from scipy.stats import norm

from vsplan import limits as L
from vsplan.camera import Camera
from vsplan.geometry import Pose, camera_from_parent, matrix_from_rotvec
from vsplan.imaging import (
    measure,
    measure_exact,
    measure_pixels,
    measure_scenario,
    pixel_error_matrix,
    polygon_moments,
)
from vsplan.scenario import CameraSpec, Noise, Scenario
from vsplan.target import Point, Sphere, Target

K_TRUE = np.array([[500.0, 0, 400], [0, 500, 300], [0, 0, 1]])
K_EST = np.array([[508.0, 0, 403], [0, 496, 302], [0, 0, 1]])
K_SKEW = np.array([[470.0, 3.5, 390], [0, 515, 310], [0, 0, 1]])
CAM = Camera(K_TRUE, 800, 600)


def random_target(rng, n_spheres=3, n_points=2):
    spheres = []
    while len(spheres) < n_spheres:
        z = rng.uniform(15, 35)
        c = np.array([rng.uniform(-0.35, 0.35) * z, rng.uniform(-0.25, 0.25) * z, z])
        r = rng.uniform(1.0, 3.0)
        if all(np.linalg.norm(c - s.center) > r + s.radius for s in spheres):
            spheres.append(Sphere(c, r))
    points = [
        Point([rng.uniform(-8, 8), rng.uniform(-6, 6), rng.uniform(15, 35)]) for _ in range(n_points)
    ]
    return Target(spheres, points)


def random_pose(rng, scale=0.2):
    return Pose(matrix_from_rotvec(rng.normal(size=3) * scale), rng.normal(size=3) * 1.5)


# --- oracles -------------------------------------------------------------------------------------

def limb_conic_feature(o, r, K, K_est):
    """[xc, yc, s3] in K_est-normalized coordinates from projected limb-circle points + conic fit."""
    o = np.asarray(o, float)
    d2 = o @ o
    q = o * (1 - r**2 / d2)  # centre of the tangent circle
    rho = r * np.sqrt(d2 - r**2) / np.sqrt(d2)
    u = np.cross(o, [1.0, 0.3, 0.1])
    u /= np.linalg.norm(u)
    v = np.cross(o / np.sqrt(d2), u)
    th = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    P = q + rho * (np.cos(th)[:, None] * u + np.sin(th)[:, None] * v)
    H = np.linalg.inv(K_est) @ K  # pixel by the true K, read with K_est
    ph = (H @ P.T).T
    x, y = ph[:, 0] / ph[:, 2], ph[:, 1] / ph[:, 2]
    A = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], 1)
    a, b, c, d, e, f = np.linalg.svd(A)[2][-1]
    Q = np.array([[a, b / 2], [b / 2, c]])
    ctr = -0.5 * np.linalg.solve(Q, [d, e])
    k = ctr @ Q @ ctr - f
    M = k * np.linalg.inv(Q)  # ellipse {(p - c)^T M^-1 (p - c) <= 1}
    return np.array([ctr[0], ctr[1], np.trace(M) / 2])


def raycast_sphere_feature(o, r, K, K_est, width, height):
    """Rendered [xc, yc, s3] by casting a ray through every pixel centre of the image."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5, indexing="xy")
    d = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1) @ np.linalg.inv(K).T
    do = d @ o
    hit = (do > 0) & (do**2 >= (d * d).sum(1) * (o @ o - r**2))
    uu, vv = u.ravel()[hit], v.ravel()[hit]
    cu, cv = uu.mean(), vv.mean()
    N = np.array([[np.mean((uu - cu) ** 2), np.mean((uu - cu) * (vv - cv))],
                  [np.mean((uu - cu) * (vv - cv)), np.mean((vv - cv) ** 2)]]) + np.eye(2) / 12
    Ainv = np.linalg.inv(K_est[:2, :2])
    c = Ainv @ (np.array([cu, cv]) - K_est[:2, 2])
    Nn = Ainv @ N @ Ainv.T
    return np.array([c[0], c[1], 2 * np.trace(Nn)])


# --- analytic model ------------------------------------------------------------------------------

@pytest.mark.parametrize("K_est", [K_TRUE, K_EST, K_SKEW])
def test_exact_measurement_matches_projected_limb_and_points(K_est):
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(10):
        target, pose = random_target(rng), random_pose(rng)
        s = measure_exact(target, K_TRUE, K_est, pose)
        C = camera_from_parent(pose, target.centers)
        expected = []
        for c, e in zip(C, target.entities):
            if e.feature_size == 3:
                expected.append(limb_conic_feature(c, e.radius, K_TRUE, K_est))
            else:
                p = np.linalg.inv(K_est) @ K_TRUE @ c
                expected.append(p[:2] / p[2])
        worst = max(worst, np.max(np.abs(s - np.concatenate(expected))))
    assert worst < 1e-9


def test_noise_model_statistics_and_bounds():
    rng = np.random.default_rng(2)
    noise = Noise(std_px=0.5, clip_px=1.0)
    target = Target([Sphere([1, -2, 20], 3)], [Point([6, 4, 20]), Point([-5, -6, 22])])
    pose = Pose.identity()
    exact = measure_exact(target, K_TRUE, K_TRUE, pose)
    W = pixel_error_matrix(target, K_TRUE, exact)
    errs = np.array([W @ (measure(target, CAM, K_TRUE, pose, noise, rng) - exact)
                     for _ in range(2000)])
    # centroid (one clipped draw) and points: pixel errors are the clipped normal itself
    xy = errs[:, [0, 1, 3, 4, 5, 6]]
    a = noise.clip_px / noise.std_px
    var = noise.std_px**2 * (2 * norm.cdf(a) - 1 - 2 * a * norm.pdf(a)) + 2 * noise.clip_px**2 * norm.sf(a)
    assert np.max(np.abs(xy)) <= noise.clip_px + 1e-9
    assert np.all(np.abs(xy.mean(0)) < 0.03)
    assert np.all(np.abs(xy.std(0) / np.sqrt(var) - 1) < 0.05)
    # size: each boundary sample moves <= sqrt(2) clip_px, so the RMS semi-axis does too; the
    # average over ~500 samples makes it much smaller than a point's error
    size = errs[:, 2]
    assert np.max(np.abs(size)) < np.sqrt(2) * noise.clip_px
    assert 0.005 < size.std() < 0.1
    assert abs(size.mean()) < 0.01


def test_noise_is_reproducible_and_zero_noise_is_exact():
    target = Target([Sphere([1, -2, 20], 3)], [Point([6, 4, 20])])
    pose, noise = Pose.identity(), Noise(0.5, 1.0)
    a = measure(target, CAM, K_EST, pose, noise, np.random.default_rng(5))
    b = measure(target, CAM, K_EST, pose, noise, np.random.default_rng(5))
    c = measure(target, CAM, K_EST, pose, noise, np.random.default_rng(6))
    assert np.array_equal(a, b) and not np.allclose(a, c)
    # a vanishing noise keeps the polygon-boundary path: its shrink correction must be exact
    tiny = measure(target, CAM, K_EST, pose, Noise(1e-12, 1.0), np.random.default_rng(0))
    assert np.max(np.abs(tiny - measure_exact(target, K_TRUE, K_EST, pose))) < 1e-12
    assert np.array_equal(measure(target, CAM, K_EST, pose, Noise(0.0, 1.0)),
                          measure_exact(target, K_TRUE, K_EST, pose))


def test_the_smallest_allowed_sphere_has_a_defined_image():
    """Radius limits.MIN_LENGTH at distance MAX_LENGTH with focal MIN_FOCAL_PX: the image
    moments are the disc's rho^2 / 4 (rho = f r / sqrt(z^2 - r^2)), far above float underflow,
    and the noisy outline is drawn (a radius of 1e-160 made them 0 and Cholesky failed)."""
    f, r, z = L.MIN_FOCAL_PX, L.MIN_LENGTH, L.MAX_LENGTH
    cam = Camera(np.array([[f, 0, 50], [0, f, 50], [0, 0, 1]]), 100, 100)
    target = Target([Sphere([0, 0, z], r)], [])
    px = measure_pixels(target, cam, Pose.identity())
    disc = (f * r) ** 2 / (z**2 - r**2) / 4
    assert np.allclose(px[:2], [50, 50], rtol=0, atol=1e-12)
    assert abs(px[2] / disc - 1) < 1e-12 and abs(px[4] / disc - 1) < 1e-12
    assert abs(px[3]) < 1e-12 * disc
    noisy = measure_pixels(target, cam, Pose.identity(), Noise(0.5, 1.0), np.random.default_rng(0))
    assert np.all(np.isfinite(noisy))


def test_polygon_moments_closed_forms():
    # rectangle w x h: centroid at its centre, n20 = w^2/12, n02 = h^2/12, n11 = 0
    w, h = 4.0, 1.5
    rect = np.array([[1, 2], [1 + w, 2], [1 + w, 2 + h], [1, 2 + h]])
    area, c, N = polygon_moments(rect[::-1])  # clockwise works too
    assert area == pytest.approx(w * h) and np.allclose(c, [1 + w / 2, 2 + h / 2])
    assert np.allclose(N, [[w**2 / 12, 0], [0, h**2 / 12]])
    # right triangle (0,0), (a,0), (0,b): n20 = a^2/18, n11 = -a b/36
    a, b = 3.0, 2.0
    area, c, N = polygon_moments([[0, 0], [a, 0], [0, b]])
    assert area == pytest.approx(a * b / 2) and np.allclose(c, [a / 3, b / 3])
    assert np.allclose(N, [[a * a / 18, -a * b / 36], [-a * b / 36, b * b / 18]])


def test_pixel_error_matrix_is_pixel_displacement():
    target = Target([Sphere([1, -2, 20], 3)], [Point([6, 4, 20])])
    s0 = measure_exact(target, K_SKEW, K_SKEW, Pose.identity())
    s1 = measure_exact(target, K_SKEW, K_SKEW, Pose.from_rotvec([0, 1e-4, 0], [1e-3, 0, 2e-3]))
    d = pixel_error_matrix(target, K_SKEW, s0) @ (s1 - s0)
    # centroid/point: the pixel displacement itself (linear, exact)
    uv = lambda s, i: K_SKEW[:2, :2] @ s[i:i + 2]
    assert np.allclose(d[:2], uv(s1, 0) - uv(s0, 0), atol=1e-12)
    assert np.allclose(d[3:], uv(s1, 3) - uv(s0, 3), atol=1e-12)
    # size: change of f sqrt(s3) to first order
    f = np.sqrt(K_SKEW[0, 0] * K_SKEW[1, 1])
    assert d[2] == pytest.approx(f * (np.sqrt(s1[2]) - np.sqrt(s0[2])), rel=1e-3)


def test_errors_name_the_entity_and_field():
    target = Target([Sphere([0, 0, 20], 3)], [Point([0, 0, -5])])
    with pytest.raises(ValueError, match=r"point\[0\]"):
        measure_exact(target, K_TRUE, K_EST, Pose.identity())
    ok = Target([Sphere([0, 0, 20], 3)])
    with pytest.raises(ValueError, match="measurement model"):
        measure(ok, CAM, K_EST, Pose.identity(), model="ray")
    with pytest.raises(ValueError, match="rng is required"):
        measure(ok, CAM, K_EST, Pose.identity(), Noise(0.5, 1.0))
    with pytest.raises(ValueError, match="std_px"):
        measure(ok, CAM, K_EST, Pose.identity(), Noise(-0.5, 1.0), np.random.default_rng(0))
    with pytest.raises(ValueError, match="intrinsic"):
        measure(ok, CAM, np.eye(2), Pose.identity())
    far = Target([Sphere([100, 0, 20], 3)], [Point([100, 0, 20])])
    with pytest.raises(ValueError, match=r"sphere\[0\] covers no pixel"):
        measure(far, CAM, K_EST, Pose.identity(), model="rendered")
    with pytest.raises(ValueError, match=r"point\[0\] .* outside"):
        measure(Target(points=[Point([100, 0, 20])]), CAM, K_EST, Pose.identity(), model="rendered")


# --- rendered model ------------------------------------------------------------------------------

def test_rendered_silhouette_equals_ray_casting():
    rng = np.random.default_rng(3)
    for K_est in (K_EST, K_SKEW):
        for _ in range(2):
            z = rng.uniform(15, 30)
            o = np.array([rng.uniform(-0.3, 0.3) * z, rng.uniform(-0.2, 0.2) * z, z])
            r = rng.uniform(1, 3)
            cam = Camera(K_SKEW, 800, 600)
            got = measure(Target([Sphere(o, r)]), cam, K_est, Pose.identity(), model="rendered")
            want = raycast_sphere_feature(o, r, K_SKEW, K_est, 800, 600)
            assert np.max(np.abs(got - want)) < 1e-12


def test_rendered_agrees_with_analytic_within_rasterisation_error():
    """Worst centroid and RMS semi-axis errors of the rendered model, by image radius.

    Measured (200 spheres per band, fx = 500): radius 5-10 px: centroid 0.19 px, size 0.14 px;
    10-20: 0.14, 0.09; 20-50: 0.09, 0.06; 50-100: 0.06, 0.04, i.e. ~0.5 / sqrt(R) and
    ~0.35 / sqrt(R) px (the boundary's pixels average out). Asserted: 1.0 and 0.7 / sqrt(R_min).
    """
    rng = np.random.default_rng(4)
    f = np.sqrt(K_EST[0, 0] * K_EST[1, 1])
    for lo, hi in [(5, 10), (20, 50), (50, 100)]:
        wc = wr = 0.0
        for _ in range(40):
            z = rng.uniform(15, 40)
            r = rng.uniform(lo, hi) * z / K_TRUE[0, 0]
            o = np.array([rng.uniform(-0.4, 0.4) * z, rng.uniform(-0.3, 0.3) * z, z])
            t = Target([Sphere(o, r)])
            a = measure_exact(t, K_TRUE, K_EST, Pose.identity())
            b = measure(t, CAM, K_EST, Pose.identity(), model="rendered")
            wc = max(wc, np.linalg.norm(K_EST[:2, :2] @ (a[:2] - b[:2])))
            wr = max(wr, abs(f * (np.sqrt(a[2]) - np.sqrt(b[2]))))
        assert wc < 1.0 / np.sqrt(lo) and wr < 0.7 / np.sqrt(lo), (lo, wc, wr)
        assert wc > 0.01  # rasterisation does change the result


def test_rendered_points_are_pixel_centres():
    rng = np.random.default_rng(7)
    target = Target(points=[Point([rng.uniform(-8, 8), rng.uniform(-6, 6), 20]) for _ in range(50)])
    a = measure_exact(target, K_TRUE, K_TRUE, Pose.identity()).reshape(-1, 2)
    b = measure(target, CAM, K_TRUE, Pose.identity(), model="rendered").reshape(-1, 2)
    uv_a, uv_b = a @ K_TRUE[:2, :2].T + K_TRUE[:2, 2], b @ K_TRUE[:2, :2].T + K_TRUE[:2, 2]
    assert np.allclose(uv_b - 0.5, np.round(uv_b - 0.5), atol=1e-9)  # centres (i + 0.5, j + 0.5)
    assert np.max(np.abs(uv_a - uv_b)) <= 0.5 + 1e-9
    assert np.all(np.floor(uv_a) == np.floor(uv_b))  # the pixel the point falls in


def test_measure_scenario_uses_the_scenario_parts():
    target = Target([Sphere([0, 0, 20], 3)], [Point([6, 4, 20]), Point([-5, -6, 22])])
    sc = Scenario("s", CameraSpec(K_TRUE, K_EST, 800, 600, Noise(0.5, 1.0)), Pose.identity(),
                  Pose.identity(), target)
    a = measure_scenario(sc, Pose.identity(), np.random.default_rng(9))
    b = measure(target, CAM, K_EST, Pose.identity(), Noise(0.5, 1.0), np.random.default_rng(9))
    assert np.array_equal(a, b)
