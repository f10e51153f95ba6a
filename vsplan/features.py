"""Image features of points and spheres and their interaction matrices (docs/math.md §1, §7).

Every formula is written once with CasADi operations (``*_expr``), so it is a symbolic
expression inside the planner's NLP and, through the cached ``casadi.Function`` objects of
``function()``, gives numbers for the estimator, the simulator and the checks. Everything is
in normalized image coordinates (f = 1) and the camera frame (x right, y down, z forward).
Sphere feature [xc, yc, s3] with s3 = (A^2 + B^2)/2; point feature [x, y]. Numeric API (numpy
in and out): ``sphere_ellipse``, ``sphere_axes``, ``sphere_feature``, ``sphere_interaction``,
``point_feature``, ``point_interaction``.

The interaction matrix of a feature s(c) of a static entity with camera-frame centre c is
L = ds/dc · [-I, [c]x] (dc/dt = -v - w x c), with ds/dc by CasADi's exact AD, so no second
hand-written copy of §7 exists.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from .geometry import skew


# --- formulas (CasADi expressions of the camera-frame centre c and the radius r) -------------

def _depth_terms(c, r):
    x0, y0, z0 = c[0], c[1], c[2]
    D = z0**2 - r**2  # D := z0^2 - r^2 (docs/math.md §1)
    return x0, y0, z0, D


def sphere_ellipse_expr(c, r):
    """[xc, yc, n20, n11, n02] of a sphere's image, normalized coordinates (docs/math.md §1)."""
    x0, y0, z0, D = _depth_terms(c, r)
    k = r**2 / (4 * D**2)
    return ca.vertcat(
        x0 * z0 / D, y0 * z0 / D, k * (x0**2 + D), k * x0 * y0, k * (y0**2 + D)
    )


def sphere_axes_expr(c, r):
    """[A, B, phi, area] of a sphere's image: semi-axes, major-axis angle (rad), area."""
    x0, y0, z0, D = _depth_terms(c, r)
    K2 = x0**2 + y0**2 + z0**2 - r**2  # squared tangent length
    A = r * ca.sqrt(K2) / D  # the printed A lacks the square on D (docs/math.md §1)
    B = r / ca.sqrt(D)
    # The major axis is radial: phi = atan2(y0, x0) mod pi (printed arccos(y0/x0) is wrong).
    phi = ca.fmod(ca.atan2(y0, x0) + 2 * ca.pi, ca.pi)
    return ca.vertcat(A, B, phi, ca.pi * A * B)


def sphere_feature_expr(c, r):
    """[xc, yc, s3] with s3 = (A^2 + B^2)/2 = r^2 (x0^2 + y0^2 + 2D) / (2 D^2) (docs/math.md §1)."""
    x0, y0, z0, D = _depth_terms(c, r)
    return ca.vertcat(x0 * z0 / D, y0 * z0 / D, r**2 * (x0**2 + y0**2 + 2 * D) / (2 * D**2))


def point_feature_expr(c, r=0):
    """[x, y] = [X/Z, Y/Z] of a point (r is ignored: a point is a sphere of radius 0)."""
    return ca.vertcat(c[0] / c[2], c[1] / c[2])


def interaction_expr(feature_expr, c, r):
    """L = ds/dc [-I, [c]x] for a feature expression of the centre (c must be a symbol)."""
    s = feature_expr(c, r)
    return ca.mtimes(ca.jacobian(s, c), ca.horzcat(-ca.SX.eye(3), skew(c)))


# --- numeric side ------------------------------------------------------------------------------

_FEATURES = {
    "sphere_ellipse": sphere_ellipse_expr,
    "sphere_axes": sphere_axes_expr,
    "sphere_feature": sphere_feature_expr,
    "point_feature": point_feature_expr,
}


@lru_cache(maxsize=None)
def function(name: str) -> ca.Function:
    """The casadi.Function (c, r) -> value for a formula name, or name + '_interaction'."""
    c, r = ca.SX.sym("c", 3), ca.SX.sym("r")
    if name.endswith("_interaction"):
        out = interaction_expr(_FEATURES[name.replace("_interaction", "_feature")], c, r)
    else:
        out = _FEATURES[name](c, r)
    return ca.Function(name, [c, r], [out], ["c", "r"], [name])


def check_sphere(center, radius) -> tuple[np.ndarray, float]:
    """Validate a camera-frame sphere (shape (3,), finite, r > 0, in front: z0 > r)."""
    c = np.asarray(center, dtype=float)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"sphere centre must be 3 finite numbers, got {center!r}")
    r = float(radius)
    if not np.isfinite(r) or r <= 0:
        raise ValueError(f"sphere radius must be > 0, got {radius!r}")
    if c[2] <= r:
        raise ValueError(
            f"sphere is not entirely in front of the camera: z0 = {c[2]:.6g} <= r = {r:.6g}"
        )
    return c, r


def check_point(P) -> np.ndarray:
    """Validate a camera-frame point (shape (3,), finite, z > 0)."""
    P = np.asarray(P, dtype=float)
    if P.shape != (3,) or not np.all(np.isfinite(P)):
        raise ValueError(f"point must be 3 finite numbers, got {P!r}")
    if P[2] <= 0:
        raise ValueError(f"point is not in front of the camera: z = {P[2]:.6g} <= 0")
    return P


def _eval(name: str, c, r) -> np.ndarray:
    out = np.array(function(name)(c, r))
    return out.reshape(-1) if out.shape[1] == 1 else out


def sphere_ellipse(center, radius) -> np.ndarray:
    """[xc, yc, n20, n11, n02] of a camera-frame sphere's image (normalized, n = mu/area)."""
    return _eval("sphere_ellipse", *check_sphere(center, radius))


def sphere_axes(center, radius) -> np.ndarray:
    """[A, B, phi, area]: semi-major, semi-minor (normalized), major-axis angle in [0, pi).

    phi = atan2(y0, x0) mod pi (the major axis is radial). When x0 = y0 = 0 the image is a
    circle (A = B), phi is undefined and 0 is returned by convention.
    """
    return _eval("sphere_axes", *check_sphere(center, radius))


def sphere_feature(center, radius) -> np.ndarray:
    """[xc, yc, s3] of a camera-frame sphere (normalized coordinates)."""
    return _eval("sphere_feature", *check_sphere(center, radius))


def sphere_interaction(center, radius) -> np.ndarray:
    """(3, 6) interaction matrix of [xc, yc, s3] for the twist (v, w), camera frame."""
    return _eval("sphere_interaction", *check_sphere(center, radius))


def point_feature(P) -> np.ndarray:
    """[x, y] of a camera-frame point."""
    return _eval("point_feature", check_point(P), 0.0)


def point_interaction(P) -> np.ndarray:
    """(2, 6) interaction matrix of [x, y] for the twist (v, w), camera frame."""
    return _eval("point_interaction", check_point(P), 0.0)
