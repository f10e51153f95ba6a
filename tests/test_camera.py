"""vsplan.camera against independent oracles: plain perspective division, and the exact pixel
extremes of a sphere's image (limb circle, tests/oracles.py) for the frustum-plane test."""

from __future__ import annotations

import numpy as np
import pytest

from oracles import project_point_pixel, sphere_pixel_extremes, sphere_surface_pixels
from vsplan.camera import (
    Camera,
    border_lines,
    check_intrinsics,
    frustum_planes,
    normalized_from_pixel,
    pixel_from_normalized,
    project_points,
)

WIDTH, HEIGHT = 800, 600
KS = {
    "fx!=fy, cx!=w/2": np.array([[508.0, 0.0, 403.0], [0.0, 496.0, 302.0], [0.0, 0.0, 1.0]]),
    "skew": np.array([[450.0, 35.0, 380.0], [0.0, 520.0, 320.0], [0.0, 0.0, 1.0]]),
    "wide, off-centre": np.array([[250.0, -12.0, 430.0], [0.0, 240.0, 280.0], [0.0, 0.0, 1.0]]),
}


@pytest.mark.parametrize("name", KS)
def test_projection_matches_perspective_division(name, record_error):
    K = KS[name]
    rng = np.random.default_rng(10)
    P = np.column_stack([rng.uniform(-20, 20, (500, 2)), rng.uniform(0.1, 50, 500)])
    uv, z = project_points(K, P)
    ref = project_point_pixel(K, P)
    err = np.max(np.abs(uv - ref))
    record_error("project_points vs K P / z (px)", err)
    assert err < 1e-9 and np.array_equal(z, P[:, 2])
    xy = normalized_from_pixel(K, uv)
    assert np.allclose(xy, P[:, :2] / P[:, 2:], rtol=0, atol=1e-12)
    assert np.allclose(pixel_from_normalized(K, xy), uv, rtol=0, atol=1e-9)
    # Single points work too.
    assert np.allclose(project_points(K, P[0])[0], ref[:1])


@pytest.mark.parametrize("name", KS)
def test_pixel_extremes_oracle_bounds_sphere_surface(name):
    """Sanity of the oracle itself: random surface points never leave the limb extremes and
    come close to them."""
    K = KS[name]
    for center, r in [([3.0, -2.0, 15.0], 2.5), ([-9.0, 6.0, 12.0], 1.0), ([0.0, 0.0, 4.0], 3.0)]:
        ext = sphere_pixel_extremes(K, [center], [r])[0]
        uv = sphere_surface_pixels(K, center, r, n=40000)
        lo = np.array([uv[:, 0].min(), uv[:, 0].max(), uv[:, 1].min(), uv[:, 1].max()])
        span = ext[1] - ext[0]
        assert np.all(np.array([1, -1, 1, -1]) * (lo - ext) >= -1e-9)
        assert np.all(np.abs(lo - ext) < 0.01 * span)


def test_pixel_extremes_oracle_matches_tangent_plane_extremes_zero_skew(record_error):
    """docs/math.md §2: with zero skew, X_max/min = (x0 z0 +- r sqrt(x0^2 + D)) / D (and Y)."""
    K = KS["fx!=fy, cx!=w/2"]
    rng = np.random.default_rng(11)
    r = rng.uniform(0.5, 3.0, 200)
    z0 = r * rng.uniform(1.2, 15.0, 200)
    o = np.column_stack([rng.uniform(-0.8, 0.8, (200, 2)) * z0[:, None], z0])
    ext = sphere_pixel_extremes(K, o, r)
    D = z0**2 - r**2
    x_lo, x_hi = [(o[:, 0] * z0 + s * r * np.sqrt(o[:, 0] ** 2 + D)) / D for s in (-1, 1)]
    y_lo, y_hi = [(o[:, 1] * z0 + s * r * np.sqrt(o[:, 1] ** 2 + D)) / D for s in (-1, 1)]
    ref = np.column_stack([K[0, 2] + K[0, 0] * x_lo, K[0, 2] + K[0, 0] * x_hi,
                           K[1, 2] + K[1, 1] * y_lo, K[1, 2] + K[1, 1] * y_hi])
    err = np.max(np.abs(ext - ref))
    record_error("limb-circle extremes vs docs/math.md §2 closed form (px)", err)
    assert err < 1e-7


def near_border_spheres(K, n: int, seed: int, margin_px: float):
    """n random spheres each placed within a few pixels of one (random) shifted image border."""
    rng = np.random.default_rng(seed)
    N = frustum_planes(K, WIDTH, HEIGHT, margin_px)
    r = rng.uniform(0.3, 3.0, n)
    z0 = r * rng.uniform(1.05, 20.0, n)
    o = np.column_stack([rng.uniform(-0.6, 0.6, (n, 2)) * z0[:, None], z0])
    side = rng.integers(0, 4, n)
    # Move the centre along the chosen plane normal to a random signed distance near r.
    delta = r * rng.uniform(-0.03, 0.03, n)
    o = o + (r + delta - np.einsum("ij,ij->i", N[side], o))[:, None] * N[side]
    keep = o[:, 2] > r * 1.01
    return o[keep], r[keep]


@pytest.mark.parametrize("name", KS)
@pytest.mark.parametrize("margin_px", [0.0, 7.5])
def test_frustum_planes_agree_with_exact_pixel_extremes(name, margin_px, record_error):
    """Per border, n_i . o >= r  <=>  the image's pixel extreme is inside that (shifted) border,
    on ~1500 spheres near the borders; and "inside" agrees for the whole image."""
    K = KS[name]
    o, r = near_border_spheres(K, 1500, seed=12, margin_px=margin_px)
    N = frustum_planes(K, WIDTH, HEIGHT, margin_px)
    plane_margin = o @ N.T - r[:, None]  # (n, 4), length units
    ext = sphere_pixel_extremes(K, o, r)
    px_margin = np.column_stack([ext[:, 0] - margin_px, WIDTH - margin_px - ext[:, 1],
                                 ext[:, 2] - margin_px, HEIGHT - margin_px - ext[:, 3]])
    decided = np.abs(px_margin) > 1e-6  # exact ties are measure zero; skip them
    disagree = np.sum((plane_margin >= 0) != (px_margin >= 0), where=decided)
    near = np.sum(np.abs(px_margin) < 2.0)
    record_error("frustum planes vs pixel extremes: disagreements", disagree)
    assert near > 500  # the sample really probes the borders
    assert disagree == 0
    inside_planes = np.all(plane_margin >= 0, axis=1)
    inside_pixels = np.all(px_margin >= 0, axis=1)
    tie = np.any(~decided, axis=1)
    assert np.array_equal(inside_planes[~tie], inside_pixels[~tie])
    assert 0 < inside_pixels.sum() < len(r)


@pytest.mark.parametrize("name", KS)
def test_sphere_tangent_to_a_frustum_plane_touches_the_border(name, record_error):
    """n_i . o = r exactly puts the image's extreme on border i to ~1e-9 px."""
    K = KS[name]
    rng = np.random.default_rng(13)
    N = frustum_planes(K, WIDTH, HEIGHT)
    n = 400
    r = rng.uniform(0.3, 3.0, n)
    z0 = r * rng.uniform(1.5, 20.0, n)
    o = np.column_stack([rng.uniform(-0.5, 0.5, (n, 2)) * z0[:, None], z0])
    side = np.arange(n) % 4
    o = o + (r - np.einsum("ij,ij->i", N[side], o))[:, None] * N[side]
    ok = o[:, 2] > 1.01 * r
    o, r, side = o[ok], r[ok], side[ok]
    ext = sphere_pixel_extremes(K, o, r)
    border = np.array([0.0, WIDTH, 0.0, HEIGHT])[side]
    err = np.max(np.abs(ext[np.arange(len(r)), side] - border))
    record_error("extreme of a plane-tangent sphere vs border (px)", err)
    assert err < 1e-7


def test_frustum_planes_imply_sphere_in_front():
    """docs/math.md §2: the four plane tests never all hold for z0 <= r."""
    K = KS["skew"]
    N = frustum_planes(K, WIDTH, HEIGHT)
    rng = np.random.default_rng(14)
    r = rng.uniform(0.1, 5.0, 20000)
    o = np.column_stack([rng.uniform(-5, 5, (20000, 2)), r * rng.uniform(-3.0, 1.0, 20000)])
    assert not np.any(np.all(o @ N.T >= r[:, None], axis=1))


@pytest.mark.parametrize("name", KS)
def test_frustum_planes_for_points(name):
    """n_i . P > 0 for all i  <=>  the point projects strictly inside the image."""
    K = KS[name]
    rng = np.random.default_rng(15)
    P = np.column_stack([rng.uniform(-30, 30, (20000, 2)), rng.uniform(0.1, 40, 20000)])
    uv = project_point_pixel(K, P)
    inside = (uv[:, 0] > 0) & (uv[:, 0] < WIDTH) & (uv[:, 1] > 0) & (uv[:, 1] < HEIGHT)
    planes = np.all(P @ frustum_planes(K, WIDTH, HEIGHT).T > 0, axis=1)
    assert np.array_equal(inside, planes) and 0 < inside.sum() < len(P)


def test_border_lines_measure_pixel_distance():
    L = border_lines(WIDTH, HEIGHT, margin_px=5.0)
    uv1 = np.array([10.0, 20.0, 1.0])
    assert np.allclose(L @ uv1, [5.0, WIDTH - 15.0, 15.0, HEIGHT - 25.0])


# --- invalid input -------------------------------------------------------------------------------

@pytest.mark.parametrize(
    "K,match",
    [
        (np.eye(2), r"expected a \(3, 3\) intrinsic matrix"),
        ([[500, 0, 400], [0, 0, 300], [0, 0, 1]], "focal lengths must be > 0"),  # singular
        ([[0, 0, 400], [0, 500, 300], [0, 0, 1]], "focal lengths must be > 0"),  # singular
        ([[-500, 0, 400], [0, 500, 300], [0, 0, 1]], "focal lengths must be > 0"),
        ([[500, 0, 400], [3, 500, 300], [0, 0, 1]], "upper-triangular"),
        ([[500, 0, 400], [0, 500, 300], [0, 1e-3, 1]], "upper-triangular"),
        ([[500, 0, 400], [0, 500, 300], [0, 0, 2]], r"K\[2\]\[2\] = 1"),
        ([[500, 0, np.nan], [0, 500, 300], [0, 0, 1]], "non-finite"),
    ],
)
def test_bad_intrinsics_are_rejected_everywhere(K, match):
    with pytest.raises(ValueError, match=match):
        check_intrinsics(K)
    with pytest.raises(ValueError, match=match):
        Camera(K, WIDTH, HEIGHT)
    with pytest.raises(ValueError, match=match):
        frustum_planes(K, WIDTH, HEIGHT)
    with pytest.raises(ValueError, match=match):
        normalized_from_pixel(K, [1.0, 2.0])
    with pytest.raises(ValueError, match=match):
        project_points(K, [1.0, 2.0, 3.0])


def test_bad_image_size_and_points_behind_are_rejected():
    K = KS["skew"]
    with pytest.raises(ValueError, match="image size must be positive"):
        Camera(K, 0, HEIGHT)
    with pytest.raises(ValueError, match="image size must be positive"):
        frustum_planes(K, WIDTH, -1)
    with pytest.raises(ValueError, match=r"not in front of the camera .* indices \[1, 2\]"):
        project_points(K, [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 1.0, -2.0]])
    with pytest.raises(ValueError, match="not in front of the camera"):
        project_points(K, [0.0, 0.0, np.nan])
    with pytest.raises(ValueError, match=r"shape \(3,\) or \(n, 3\)"):
        project_points(K, [1.0, 2.0])
