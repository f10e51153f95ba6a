"""Detector (vsplan.detect) and renderer (vsplan.render) against the ray-cast oracle.

Ground truth is the exact silhouette conic of each ball from tests/oracles.py (Gauss-Legendre
moments of the ray/sphere discriminant, no vsplan formula), mapped to pixels by K. Some test
images are made by the oracle alone (ray casting with supersampling, flat colour), so the
detector is never checked only against vsplan's own renderer.
"""

from __future__ import annotations

import numpy as np
import pytest

from oracles import project_point_pixel, raycast_sphere_mask, silhouette_moments
from vsplan import detect, render
from vsplan.geometry import Pose
from vsplan.imaging import features_from_pixels
from vsplan.target import Point, Sphere, Target

K = np.array([[420.0, 0.0, 161.0], [0.0, 400.0, 118.0], [0.0, 0.0, 1.0]])
W, H = 320, 240
RED, BLUE = (0.9, 0.15, 0.1), (0.1, 0.3, 0.9)


def exact_conic_px(center, radius):
    """Pixel centre (2,) and semi-axes (A >= B) of the exact silhouette conic (oracle)."""
    m = silhouette_moments(center, radius)
    A = K[:2, :2]
    M = A @ m.M @ A.T
    return A @ [m.xc, m.yc] + K[:2, 2], np.sqrt(np.linalg.eigvalsh(M))[::-1]


def oracle_image(balls, rng, noise_grey=2.0, s=4, bg=0.45):
    """Flat-coloured balls [(centre, radius, rgb)] over grey, anti-aliased by s x s ray casting."""
    img = np.full((H, W, 3), bg)
    for c, r, rgb in balls:
        cover = raycast_sphere_mask(K, W, H, c, r, s).reshape(H, s, W, s).mean(axis=(1, 3))
        img += (np.asarray(rgb) - img) * cover[..., None]
    return np.clip(img + rng.normal(0, noise_grey / 255.0, img.shape), 0, 1)


BALLS = [  # camera frame: on axis, off axis (elongated), small, large
    ((0.0, 0.0, 30.0), 2.0), ((-5.0, 3.5, 25.0), 2.5), ((6.0, -4.0, 40.0), 1.0),
    ((3.0, 2.0, 18.0), 3.0),
]


@pytest.mark.parametrize("c, r", BALLS)
def test_sphere_on_oracle_image_matches_exact_conic(c, r, record_error):
    rng = np.random.default_rng(3)
    img = oracle_image([(np.array(c), r, RED)], rng)
    det = detect.detect(img, [detect.Look("sphere[0]", "sphere", RED)], "oracle.png")[0]
    centre, axes = exact_conic_px(c, r)
    assert not det.blob.cut and det.blob.arc == 1.0
    record_error("detect: oracle image, centre vs exact conic (px)",
                 np.abs(det.blob.center - centre).max())
    record_error("detect: oracle image, axes vs exact conic (px)",
                 np.abs(np.array(det.blob.axes[:2]) - axes).max())
    assert np.abs(det.blob.center - centre).max() < 0.03
    assert np.abs(np.array(det.blob.axes[:2]) - axes).max() < 0.04


def test_features_are_normalized_with_the_believed_K():
    c, r = np.array([-5.0, 3.5, 25.0]), 2.5
    img = oracle_image([(c, r, RED)], np.random.default_rng(4))
    K_est = K * [[1.03, 1, 1.01], [1, 0.98, 0.99], [1, 1, 1]]
    px = detect.detect(img, [detect.Look("sphere[0]", "sphere", RED)], "x")[0].pixels
    f = features_from_pixels(Target([Sphere(c, r)], []), K_est, px)
    centre, _ = exact_conic_px(c, r)
    m = silhouette_moments(c, r)
    A, Ae = K[:2, :2], np.linalg.inv(K_est[:2, :2])
    M_est = Ae @ (A @ m.M @ A.T) @ Ae.T  # the pixel conic seen through K_est (docs/math.md §8)
    xy = Ae @ (centre - K_est[:2, 2])
    assert np.allclose(f[:2], xy, atol=0.03 / K[0, 0])
    assert f[2] == pytest.approx(0.5 * np.trace(M_est), rel=2e-3)


def test_vsplan_renderer_shaded_blurred_noisy_matches_exact_conic():
    """Lambertian shading, blur 0.7 px, noise 2 grey levels: centre <= 0.1, axes <= 0.2 px."""
    spheres = [Sphere(c, r, RED if i % 2 == 0 else BLUE) for i, (c, r) in enumerate(BALLS[:2])]
    tgt = Target(spheres, [])
    opt = render.RenderOptions(blur_px=0.7, noise_grey=2.0)
    img = render.render_view(tgt, K, W, H, Pose.identity(), np.random.default_rng(5), opt) / 255.0
    looks = [detect.Look(f"sphere[{i}]", "sphere", s.color) for i, s in enumerate(spheres)]
    for d, (c, r) in zip(detect.detect(img, looks, "render.png"), BALLS[:2]):
        centre, axes = exact_conic_px(c, r)
        assert np.abs(d.blob.center - centre).max() < 0.1
        assert np.abs(np.array(d.blob.axes[:2]) - axes).max() < 0.2


def test_render_jitter_moves_each_image_by_its_offset():
    """Given offsets move each entity's image by exactly that much (detected vs exact)."""
    c, r = np.array(BALLS[0][0]), BALLS[0][1]
    P = np.array([2.0, -3.0, 20.0])
    tgt = Target([Sphere(c, r, RED)], [Point(P, color=BLUE, size_px=8)])
    off = np.array([[1.3, -0.7], [-0.6, 0.9]])
    img = render.render_view(tgt, K, W, H, Pose.identity(), np.random.default_rng(2),
                             render.RenderOptions(noise_grey=1.0), off)
    looks = [detect.Look("sphere[0]", "sphere", RED), detect.Look("point[0]", "point", BLUE)]
    sph, pnt = detect.detect(img, looks, "jitter.png")
    assert np.abs(sph.blob.center - exact_conic_px(c, r)[0] - off[0]).max() < 0.05
    assert np.abs(pnt.blob.centroid - project_point_pixel(K, P) - off[1]).max() < 0.05


def test_point_marker_centroid_matches_projection():
    P = np.array([[2.0, -1.0, 20.0], [-4.0, 3.0, 26.0]])
    tgt = Target([], [Point(P[0], color=RED, size_px=7), Point(P[1], color=BLUE, size_px=9)])
    opt = render.RenderOptions(blur_px=0.7, noise_grey=2.0)
    img = render.render_view(tgt, K, W, H, Pose.identity(), np.random.default_rng(6), opt) / 255.0
    looks = [detect.Look("point[0]", "point", RED), detect.Look("point[1]", "point", BLUE)]
    for d, p in zip(detect.detect(img, looks, "points.png"), P):
        assert np.abs(d.blob.centroid - project_point_pixel(K, p)).max() < 0.08


def test_cut_sphere_is_reported_cut_and_fitted_from_its_arc():
    c, r = np.array([-10.7, 0.0, 30.0]), 2.0  # about 30 % of its width beyond the left border
    img = oracle_image([(c, r, RED)], np.random.default_rng(7))
    det = detect.detect(img, [detect.Look("sphere[0]", "sphere", RED)], "cut.png")[0]
    centre, axes = exact_conic_px(c, r)
    assert det.blob.cut and 0.5 <= det.blob.arc < 1.0
    assert np.abs(det.blob.center - centre).max() < 0.2
    assert np.abs(np.array(det.blob.axes[:2]) - axes).max() < 0.2


def test_bad_inputs_name_the_entity_and_the_image(tmp_path):
    rng = np.random.default_rng(8)
    look = detect.Look("sphere[1]", "sphere", RED)
    far_cut = oracle_image([(np.array([-12.9, 0.0, 30.0]), 2.0, RED)], rng)
    with pytest.raises(detect.DetectionError, match=r"^cut\.png: sphere\[1\]: cut by the image "
                       r"border, \d+ % of its outline left"):
        detect.detect(far_cut, [look], "cut.png")
    empty = oracle_image([(np.array([0.0, 0.0, 30.0]), 2.0, BLUE)], rng)
    with pytest.raises(detect.DetectionError, match=r"^a\.png: sphere\[1\] \(#e6261a\): not found"):
        detect.detect(empty, [look], "a.png")
    two = oracle_image([(np.array([-5.0, 0.0, 30.0]), 2.0, RED), (np.array([5.0, 0, 30.0]), 1.5, RED)],
                       rng)
    with pytest.raises(detect.DetectionError, match=r"^b\.png: sphere\[1\] \(#e6261a\): two blobs "
                       r"claim its colour"):
        detect.detect(two, [look], "b.png")
    with pytest.raises(detect.DetectionError, match="no such image file"):
        detect.read_image(tmp_path / "missing.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(detect.DetectionError, match=r"junk\.png: cannot read the image"):
        detect.read_image(tmp_path / "junk.png")
    render.write_png(tmp_path / "small.png", np.zeros((10, 12, 3), np.uint8))
    with pytest.raises(detect.DetectionError, match=r"small\.png: image is 12x10 px, "
                       r"camera.image_size is 320x240"):
        detect.read_image(tmp_path / "small.png", (W, H))


def test_png_roundtrip_is_exact(tmp_path):
    img = np.random.default_rng(9).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    render.write_png(tmp_path / "x.png", img)
    assert np.array_equal(detect.read_image(tmp_path / "x.png", (7, 5)), img)
