"""vsplan.features against independent oracles (tests/oracles.py): ray-cast silhouettes,
quadrature of the ray/sphere hit region, finite differences of exact rigid motion, and the
closed forms of docs/math.md §1 and §7 as a second derivation."""

from __future__ import annotations

import numpy as np
import pytest

from oracles import (
    mask_moments,
    numeric_interaction,
    point_interaction_closed_form,
    project_point_pixel,
    raster_moments,
    raycast_sphere_mask,
    silhouette_moments,
    sphere_interaction_closed_form,
)
from vsplan.features import (
    point_feature,
    point_interaction,
    sphere_axes,
    sphere_ellipse,
    sphere_feature,
    sphere_interaction,
)

# A K with fx != fy, cx != width/2 and skew, and an 800 x 600 image (pixel-sum tests).
K_SKEW = np.array([[508.0, 6.0, 403.0], [0.0, 496.0, 302.0], [0.0, 0.0, 1.0]])
WIDTH, HEIGHT = 800, 600


def random_spheres(seed: int, n: int) -> list[tuple[np.ndarray, float]]:
    """n well-conditioned camera-frame spheres (z0 >= 2.5 r) seen within ~35 deg of the axis."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        r = rng.uniform(0.5, 3.0)
        z0 = rng.uniform(2.5 * r, 12 * r)
        x0, y0 = rng.uniform(-0.7, 0.7, size=2) * z0
        out.append((np.array([x0, y0, z0]), r))
    return out


SPECIAL = [
    (np.array([0.0, 4.0, 20.0]), 3.0),  # x0 = 0: major axis vertical, phi = pi/2
    (np.array([5.0, 0.0, 20.0]), 3.0),  # y0 = 0: phi = 0
    (np.array([-5.0, 0.0, 20.0]), 3.0),  # y0 = 0 with x0 < 0: phi = 0 (mod pi)
    (np.array([0.0, 0.0, 20.0]), 3.0),  # x0 = y0 = 0: circle, phi undefined (0 by convention)
]
SPHERES = random_spheres(1, 10) + SPECIAL


def angle_mod_pi(a: float, b: float) -> float:
    """Distance between two axis orientations (rad), modulo pi."""
    d = (a - b) % np.pi
    return min(d, np.pi - d)


def ellipse_errors(code_ellipse, code_axes, code_s3, m) -> dict[str, float]:
    """Errors of the code's ellipse against oracle moments m: centroid relative to A, the
    second moments relative to n20 + n02, area, A, B and s3 relative, phi in rad."""
    A, B, phi = m.axes()
    scale_n = m.n20 + m.n02
    err = {
        "centroid/A": np.max(np.abs(code_ellipse[:2] - [m.xc, m.yc])) / A,
        "n_ij": np.max(np.abs(code_ellipse[2:] - [m.n20, m.n11, m.n02])) / scale_n,
        "area": abs(code_axes[3] / m.area - 1.0),
        "A": abs(code_axes[0] / A - 1.0),
        "B": abs(code_axes[1] / B - 1.0),
        "s3": abs(code_s3 / m.s3 - 1.0),
    }
    # phi is ill-conditioned for near-circles: a moment error e moves it by about
    # e (A^2 + B^2) / (A^2 - B^2), so compare the error scaled back by that factor.
    d_phi = angle_mod_pi(code_axes[2], phi) if A > B else 0.0
    err["phi (A^2-B^2)/(A^2+B^2)"] = d_phi * (A**2 - B**2) / (A**2 + B**2)
    return err


@pytest.mark.parametrize("center,radius", SPHERES)
def test_sphere_ellipse_matches_quadrature_of_ray_hits(center, radius, record_error):
    m = silhouette_moments(center, radius)
    err = ellipse_errors(sphere_ellipse(center, radius), sphere_axes(center, radius),
                         sphere_feature(center, radius)[2], m)
    for name, e in err.items():
        record_error(f"sphere {name} vs quadrature of ray hits", e)
    assert max(err.values()) < 1e-9, err


@pytest.mark.parametrize("center,radius", SPHERES)
def test_sphere_ellipse_matches_fine_raster(center, radius, record_error):
    m = raster_moments(center, radius, n=1500)
    err = ellipse_errors(sphere_ellipse(center, radius), sphere_axes(center, radius),
                         sphere_feature(center, radius)[2], m)
    for name, e in err.items():
        record_error(f"sphere {name} vs 1500^2 raster", e)
    assert max(err.values()) < 1e-4, err


def pixel_spheres() -> list[tuple[np.ndarray, float]]:
    """Spheres whose image is inside the 800 x 600 image of K_SKEW, 40-150 px across."""
    rng = np.random.default_rng(2)
    out = []
    while len(out) < 8:
        r = rng.uniform(1.0, 3.0)
        z0 = rng.uniform(8.0, 25.0) * r / 2.0
        x0, y0 = rng.uniform(-0.5, 0.5) * z0, rng.uniform(-0.35, 0.35) * z0
        out.append((np.array([x0, y0, z0]), r))
    return out + [(np.array([0.0, 1.5, 12.0]), 2.0), (np.array([-2.0, 0.0, 12.0]), 2.0),
                  (np.array([0.0, 0.0, 12.0]), 2.0)]


@pytest.mark.parametrize("center,radius", pixel_spheres())
def test_sphere_ellipse_matches_pixel_sums_of_ray_cast_mask(center, radius, record_error):
    """Eqs (5)-(6) with I = 1 on a ray-cast 800 x 600 image (2x2 rays per pixel), normalized
    with K^-1; the tolerance is set by the pixel grid, not by the formulas."""
    mask = raycast_sphere_mask(K_SKEW, WIDTH, HEIGHT, center, radius, supersample=2)
    assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    m = mask_moments(mask, K_SKEW, supersample=2)
    err = ellipse_errors(sphere_ellipse(center, radius), sphere_axes(center, radius),
                         sphere_feature(center, radius)[2], m)
    A_px = m.axes()[0] * K_SKEW[0, 0]
    for name, e in err.items():
        record_error(f"sphere {name} vs ray-cast pixel sums", e)
    tol = 0.3 / A_px  # a fraction of a pixel relative to the semi-axis in pixels
    assert max(err.values()) < tol, (err, tol)


def test_special_cases_orientation_and_circle():
    """x0 = 0 gives phi = pi/2, y0 = 0 gives phi = 0, x0 = y0 = 0 a circle with phi = 0 (the
    documented convention) and A = B; the oracle agrees wherever phi is defined."""
    A, B, phi, _ = sphere_axes([0.0, 4.0, 20.0], 3.0)
    assert A > B and phi == pytest.approx(np.pi / 2, abs=1e-15)
    for x0 in (5.0, -5.0):
        A, B, phi, _ = sphere_axes([x0, 0.0, 20.0], 3.0)
        assert A > B and angle_mod_pi(phi, 0.0) < 1e-15 and 0.0 <= phi < np.pi
    A, B, phi, _ = sphere_axes([0.0, 0.0, 20.0], 3.0)
    assert A == pytest.approx(B, rel=1e-15) and phi == 0.0
    m = silhouette_moments([0.0, 0.0, 20.0], 3.0)
    assert abs(m.n11) < 1e-15 and m.n20 == pytest.approx(m.n02, rel=1e-12)
    # phi is always in [0, pi), including on the branch cut of atan2 (y0 = -0.0, x0 < 0).
    for c in ([-5.0, -0.0, 20.0], [-5.0, -1e-300, 20.0], [-5.0, 1e-300, 20.0], [-0.0, -0.0, 9.0]):
        phi = sphere_axes(c, 3.0)[2]
        assert 0.0 <= phi < np.pi and angle_mod_pi(phi, 0.0) < 1e-12


def test_paper_printed_semi_major_axis_is_wrong_by_sqrt_D(record_error):
    """docs/math.md §1: the printed A = sqrt(r^2 K2 / D) (f = 1) is the true A times sqrt(D)."""
    for center, r in SPHERES[:10]:
        x0, y0, z0 = center
        D, K2 = z0**2 - r**2, center @ center - r**2
        A_true = silhouette_moments(center, r).axes()[0]
        A_printed = np.sqrt(r**2 * K2 / D)
        record_error("printed A / true A - sqrt(D)", abs(A_printed / A_true / np.sqrt(D) - 1.0))
        assert A_printed / A_true == pytest.approx(np.sqrt(D), rel=1e-10)
        assert abs(A_printed / A_true - 1.0) > 1.0  # not a small discrepancy: D >= 5 here
        assert sphere_axes(center, r)[0] == pytest.approx(A_true, rel=1e-10)


def test_paper_printed_orientation_is_wrong():
    """docs/math.md §1: printed phi = arccos(y0/x0) is NaN for |y0| > |x0| and wrong otherwise."""
    center, r = np.array([2.0, 1.0, 20.0]), 3.0
    phi_true = silhouette_moments(center, r).axes()[2]
    assert angle_mod_pi(np.arccos(1.0 / 2.0), phi_true) > 0.5
    with np.errstate(invalid="ignore"):
        assert np.isnan(np.arccos(2.0 / 1.0))
    assert angle_mod_pi(sphere_axes(center, r)[2], phi_true) < 1e-12


def relative_row_error(L: np.ndarray, L_ref: np.ndarray) -> float:
    """max over rows of |L - L_ref|_inf / |L_ref|_inf (rows have very different scales)."""
    return float(np.max(np.abs(L - L_ref).max(axis=1) / np.abs(L_ref).max(axis=1)))


INTERACTION_SPHERES = random_spheres(3, 20) + SPECIAL


@pytest.mark.parametrize("center,radius", INTERACTION_SPHERES)
def test_sphere_interaction_matches_finite_differences_of_ray_hit_moments(center, radius, record_error):
    """L of [xc, yc, s3] against central differences (exact SE(3) motion, Richardson) of the
    quadrature oracle's moments: no formula of the code enters the reference."""
    L = sphere_interaction(center, radius)
    L_fd = numeric_interaction(lambda c: silhouette_moments(c, radius).feature(), center)
    e = relative_row_error(L, L_fd)
    record_error("sphere L vs FD of quadrature moments (rel/row)", e)
    assert e < 1e-6


@pytest.mark.parametrize("center,radius", INTERACTION_SPHERES)
def test_sphere_interaction_matches_closed_forms_and_fd_of_feature(center, radius, record_error):
    """Second derivation: Chaumette's ellipse rows with mu := M and the printed L_s3 of
    docs/math.md §7 (fed with oracle moments); also central differences of sphere_feature itself."""
    L = sphere_interaction(center, radius)
    e_closed = relative_row_error(L, sphere_interaction_closed_form(center, radius))
    e_fd = relative_row_error(
        L, numeric_interaction(lambda c: sphere_feature(c, radius), center))
    record_error("sphere L vs docs/math.md §7 closed forms (rel/row)", e_closed)
    record_error("sphere L vs FD of sphere_feature (rel/row)", e_fd)
    assert e_closed < 1e-10 and e_fd < 1e-8


def random_points(seed: int, n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    pts = [np.array([*(rng.uniform(-0.8, 0.8, 2) * z), z]) for z in rng.uniform(0.5, 50.0, n)]
    return pts + [np.array([0.0, 0.0, 3.0]), np.array([0.0, -2.0, 5.0]), np.array([1.0, 0.0, 2.0])]


@pytest.mark.parametrize("P", random_points(4, 20))
def test_point_feature_and_interaction(P, record_error):
    """x = X/Z by plain division; L against central differences of the division under exact
    motion and against the closed form of docs/math.md §7."""
    f_ref = project_point_pixel(np.eye(3), P)
    e_f = np.max(np.abs(point_feature(P) - f_ref)) / max(1.0, np.max(np.abs(f_ref)))
    L = point_interaction(P)
    e_fd = relative_row_error(L, numeric_interaction(lambda X: project_point_pixel(np.eye(3), X), P))
    e_closed = relative_row_error(L, point_interaction_closed_form(P))
    record_error("point feature vs division", e_f)
    record_error("point L vs FD of division (rel/row)", e_fd)
    record_error("point L vs docs/math.md §7 closed form (rel/row)", e_closed)
    assert e_f < 1e-15 and e_fd < 1e-6 and e_closed < 1e-13


def test_sphere_feature_of_tiny_sphere_tends_to_point():
    """A vanishing sphere's centroid and L rows tend to those of its centre point."""
    P = np.array([1.5, -2.0, 10.0])
    f, L = sphere_feature(P, 1e-6), sphere_interaction(P, 1e-6)
    assert np.allclose(f[:2], point_feature(P), atol=1e-12) and f[2] < 1e-13
    assert np.allclose(L[:2], point_interaction(P), atol=1e-10)


# --- invalid input -------------------------------------------------------------------------------

SPHERE_FUNCTIONS = [sphere_ellipse, sphere_axes, sphere_feature, sphere_interaction]


@pytest.mark.parametrize("fn", SPHERE_FUNCTIONS)
@pytest.mark.parametrize(
    "center,radius,match",
    [
        ([0.0, 0.0, 2.0], 2.0, "not entirely in front of the camera: z0 = 2 <= r = 2"),
        ([1.0, 0.0, 1.5], 2.0, "not entirely in front"),
        ([0.0, 0.0, -10.0], 1.0, "not entirely in front"),
        ([0.0, 0.0, 10.0], 0.0, "radius must be > 0"),
        ([0.0, 0.0, 10.0], -1.0, "radius must be > 0"),
        ([0.0, 0.0, 10.0], np.nan, "radius must be > 0"),
        ([0.0, 0.0, 10.0], np.inf, "radius must be > 0"),
        ([0.0, np.nan, 10.0], 1.0, "centre must be 3 finite numbers"),
        ([0.0, 10.0], 1.0, "centre must be 3 finite numbers"),
    ],
)
def test_sphere_functions_reject_impossible_spheres(fn, center, radius, match):
    with pytest.raises(ValueError, match=match):
        fn(center, radius)


@pytest.mark.parametrize("fn", [point_feature, point_interaction])
@pytest.mark.parametrize(
    "P,match",
    [
        ([1.0, 2.0, 0.0], "not in front of the camera: z = 0 <= 0"),
        ([1.0, 2.0, -3.0], "not in front of the camera"),
        ([1.0, np.inf, 3.0], "3 finite numbers"),
        ([1.0, 2.0], "3 finite numbers"),
    ],
)
def test_point_functions_reject_impossible_points(fn, P, match):
    with pytest.raises(ValueError, match=match):
        fn(P)


def test_no_nan_near_the_limits_of_validity():
    """Just in front (z0 = r (1 + 1e-9)) or far off-axis the outputs are finite, never NaN."""
    for center, r in [([0.0, 0.0, 1.0 + 1e-9], 1.0), ([1e3, -1e3, 2.0], 1.0),
                      ([0.0, 0.0, 1e8], 1e-3)]:
        for fn in SPHERE_FUNCTIONS:
            assert np.all(np.isfinite(fn(center, r)))
    for P in ([0.0, 0.0, 1e-12], [1e6, 1e6, 1e-3]):
        assert np.all(np.isfinite(point_feature(P))) and np.all(np.isfinite(point_interaction(P)))
