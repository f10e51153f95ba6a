"""Pinhole camera: intrinsics, pixel <-> normalized coordinates, projection, frustum planes.

Pixel coordinates (u, v): u right, v down, the image covers u in [0, width], v in [0, height];
pixel (i, j) is the unit square with top-left corner (i, j), so its centre is (i + 0.5, j + 0.5).
K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] maps normalized (x, y, 1) to (u, v, 1).
``pixel_point_expr`` / ``pixel_ellipse_expr`` write that map once as CasADi expressions of the
intrinsics vector k = (fx, fy, cx, cy, s), so the estimator differentiates it in k.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np


def check_intrinsics(K) -> np.ndarray:
    """Return K as a (3, 3) float array or raise ValueError naming what is wrong."""
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise ValueError(f"expected a (3, 3) intrinsic matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError("intrinsic matrix has non-finite entries")
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0:
        raise ValueError("intrinsic matrix must be upper-triangular ([[fx, s, cx], [0, fy, cy], [0, 0, 1]])")
    if K[2, 2] != 1:
        raise ValueError(f"intrinsic matrix must have K[2][2] = 1, got {K[2, 2]}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"focal lengths must be > 0, got fx = {K[0, 0]}, fy = {K[1, 1]}")
    return K


def intrinsics_vector(K) -> np.ndarray:
    """k = (fx, fy, cx, cy, s) of an intrinsic matrix (px)."""
    K = check_intrinsics(K)
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]])


def intrinsics_matrix(k) -> np.ndarray:
    """K (3, 3) of k = (fx, fy, cx, cy[, s]) (px; s = 0 when absent)."""
    k = np.asarray(k, dtype=float).reshape(-1)
    s = k[4] if k.size > 4 else 0.0
    return check_intrinsics([[k[0], s, k[2]], [0.0, k[1], k[3]], [0.0, 0.0, 1.0]])


def pixel_point_expr(k, xy):
    """Pixel (u, v) of a normalized point xy for k = (fx, fy, cx, cy, s): K (x, y, 1)."""
    return ca.vertcat(k[0] * xy[0] + k[4] * xy[1] + k[2], k[1] * xy[1] + k[3])


def pixel_ellipse_expr(k, e):
    """[u, v, N20, N11, N02] (px, px^2) of a normalized ellipse e = [xc, yc, n20, n11, n02].

    An affine map moves the centroid with it and the area-normalized moment tensor N to
    A N A^T, A = [[fx, s], [0, fy]] (docs/math.md §8).
    """
    fx, fy, s = k[0], k[1], k[4]
    n20, n11, n02 = e[2], e[3], e[4]
    return ca.vertcat(
        pixel_point_expr(k, e[:2]),
        fx * fx * n20 + 2 * fx * s * n11 + s * s * n02,
        fy * (fx * n11 + s * n02),
        fy * fy * n02,
    )


@lru_cache(maxsize=None)
def pixel_function(size: int) -> ca.Function:
    """casadi.Function (k (5,), q) -> pixel quantities for a point (size 2) or ellipse (size 5)."""
    k, q = ca.SX.sym("k", 5), ca.SX.sym("q", size)
    out = pixel_point_expr(k, q) if size == 2 else pixel_ellipse_expr(k, q)
    return ca.Function(f"pixel{size}", [k, q], [out])


@dataclass(frozen=True)
class Camera:
    """Intrinsics K (3, 3) and image size in pixels."""

    K: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        object.__setattr__(self, "K", check_intrinsics(self.K))
        if not (int(self.width) > 0 and int(self.height) > 0):
            raise ValueError(f"image size must be positive, got {self.width} x {self.height}")

    def with_K(self, K) -> "Camera":
        return Camera(K, self.width, self.height)


def pixel_from_normalized(K, xy) -> np.ndarray:
    """Pixel (u, v) of normalized image points xy, shape (2,) or (n, 2)."""
    xy = np.asarray(xy, dtype=float)
    K = check_intrinsics(K)
    return xy @ K[:2, :2].T + K[:2, 2]


def normalized_from_pixel(K, uv) -> np.ndarray:
    """Normalized (x, y) of pixel points uv, shape (2,) or (n, 2)."""
    uv = np.asarray(uv, dtype=float)
    K = check_intrinsics(K)
    return (uv - K[:2, 2]) @ np.linalg.inv(K[:2, :2]).T


def project_points(K, P) -> tuple[np.ndarray, np.ndarray]:
    """Pixels and depths of camera-frame points P, shape (n, 3) -> ((n, 2), (n,)).

    λ [u, v, 1]^T = K P with λ = z (docs/math.md §8 on eq 1: the printed form lacks the division).
    """
    P = np.atleast_2d(np.asarray(P, dtype=float))
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"points must have shape (3,) or (n, 3), got {np.shape(P)}")
    z = P[:, 2]
    bad = np.flatnonzero(~(z > 0))
    if bad.size:
        raise ValueError(
            f"points not in front of the camera (z <= 0 or not finite) at indices {bad.tolist()}"
        )
    return pixel_from_normalized(K, P[:, :2] / z[:, None]), z


def border_lines(width: float, height: float, margin_px: float = 0.0) -> np.ndarray:
    """Image border lines l_i (4, 3) in pixels, l_i . (u, v, 1) >= 0 inside (docs/math.md §2).

    Each line is moved inward by margin_px; (l_i0, l_i1) is a unit vector, so l_i . (u, v, 1)
    is the distance in pixels from the (shifted) border.
    """
    m = margin_px
    return np.array(
        [[1.0, 0.0, -m], [-1.0, 0.0, width - m], [0.0, 1.0, -m], [0.0, -1.0, height - m]]
    )


def frustum_planes(K, width: float, height: float, margin_px: float = 0.0) -> np.ndarray:
    """Unit inward normals n_i = K^T l_i / |K^T l_i| (4, 3) of the frustum side planes.

    A sphere (centre o, radius r, camera frame) lies inside the image shrunk by margin_px
    iff n_i . o >= r for i = 1..4 (docs/math.md §2, the linear plane form); a point iff n_i . P >= 0.
    """
    if not (width > 0 and height > 0):
        raise ValueError(f"image size must be positive, got {width} x {height}")
    K = check_intrinsics(K)
    return np.array(frustum_planes_expr(ca.DM(K), width, height, [margin_px] * 4))


def frustum_planes_expr(K, width, height, margins):
    """frustum_planes with each border (left, right, top, bottom) moved in by its own margin
    (px); CasADi expressions of K (3, 3), the image size and the margins (4,)."""
    m = [margins[i] for i in range(4)]
    L = ca.vertcat(ca.horzcat(1, 0, -m[0]), ca.horzcat(-1, 0, width - m[1]),
                   ca.horzcat(0, 1, -m[2]), ca.horzcat(0, -1, height - m[3]))
    N = ca.mtimes(L, K)
    return N / ca.repmat(ca.sqrt(ca.sum2(N * N)), 1, 3)
