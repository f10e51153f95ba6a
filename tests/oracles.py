"""Independent oracles for vsplan's tests: ray casting, rasterising, quadrature, rigid motion.

Nothing in this module imports vsplan. Each oracle re-derives what it needs from first
principles (a ray through a pixel centre, the ray/sphere quadratic, the matrix exponential of
a twist, plain perspective division), so a test that compares vsplan with an oracle compares
two independent derivations, never the code with itself. Conventions are those of
docs/design.md §3 and vsplan/camera.py:

* camera frame x right, y down, z forward; normalized coordinates (x, y) = (X/Z, Y/Z);
* K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]], pixel = K . normalized;
* pixel (i, j) (column i, row j) is the unit square with top-left corner (i, j), its centre is
  (i + 0.5, j + 0.5); an image is width x height pixels, masks are indexed [row, column];
* a twist (v, w) is the camera velocity in the camera frame, translation first; a static point
  moves in the camera frame as dP/dt = -v - w x P;
* moments are those of eqs (5)-(6) with I = 1 on the silhouette, in normalized coordinates:
  n_ij = mu_ij / area and the ellipse matrix M = 4 n (docs/math.md §1).

Oracles, cheapest first for each need:

* silhouette moments: ``raycast_sphere_mask`` + ``mask_moments`` (pixel sums, what a camera
  sees, accuracy limited by the pixel grid), ``raster_moments`` (fine grid directly in
  normalized coordinates, ~1e-5 relative), ``silhouette_moments`` (exact column intervals
  from the ray/sphere quadratic + Gauss-Legendre quadrature, ~1e-14 relative);
* ``project_point_pixel``: plain perspective division;
* ``se3_exp``, ``moved_point`` and ``numeric_interaction``: exact rigid motion of a static point
  under a camera twist (scipy's matrix exponential of the 4x4 twist) and central finite
  differences with Richardson extrapolation, giving interaction-matrix oracles;
* ``point_interaction_closed_form``, ``sphere_interaction_closed_form``: the closed forms of
  docs/math.md §7 transcribed literally (a second derivation, fed with oracle moments);
* ``sphere_pixel_extremes``: exact pixel extremes of a sphere's image from its limb (tangent)
  circle, dense sampling + bracket refinement, vectorised over many spheres.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Callable, NamedTuple

import numpy as np
import scipy.linalg


# --- small helpers (own copies on purpose: the oracles must not share code with vsplan) -------

def _skew(w) -> np.ndarray:
    """[w]x for w of shape (3,)."""
    x, y, z = np.asarray(w, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _rays_from_pixels(K, u, v) -> tuple[np.ndarray, np.ndarray]:
    """Normalized (x, y) of pixel coordinates (u, v) by back-substitution in K (upper-triangular)."""
    K = np.asarray(K, dtype=float)
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return x, y


# --- moments ----------------------------------------------------------------------------------

class Moments(NamedTuple):
    """Silhouette moments in normalized coordinates: area m00, centroid, n_ij = mu_ij / m00."""

    area: float
    xc: float
    yc: float
    n20: float
    n11: float
    n02: float

    @property
    def M(self) -> np.ndarray:
        """Ellipse matrix M = 4 n (docs/math.md §1): the silhouette is (p-c)^T M^-1 (p-c) <= 1."""
        return 4.0 * np.array([[self.n20, self.n11], [self.n11, self.n02]])

    def axes(self) -> tuple[float, float, float]:
        """(A, B, phi): semi-axes from the eigenvalues A^2 >= B^2 of M; phi in [0, pi) (rad)."""
        lam, vec = np.linalg.eigh(self.M)
        phi = float(np.arctan2(vec[1, 1], vec[0, 1]) % np.pi)
        return float(np.sqrt(lam[1])), float(np.sqrt(max(lam[0], 0.0))), phi

    @property
    def s3(self) -> float:
        """Size feature s3 = (A^2 + B^2)/2 = (M20 + M02)/2 (docs/math.md §1)."""
        return float(2.0 * (self.n20 + self.n02))

    def ellipse(self) -> np.ndarray:
        """[xc, yc, n20, n11, n02], the layout of vsplan.features.sphere_ellipse."""
        return np.array([self.xc, self.yc, self.n20, self.n11, self.n02])

    def feature(self) -> np.ndarray:
        """[xc, yc, s3], the layout of vsplan.features.sphere_feature."""
        return np.array([self.xc, self.yc, self.s3])


def _moments_of_samples(x: np.ndarray, y: np.ndarray, cell_area: float) -> Moments:
    """Moments of equal-weight samples (x, y) each standing for cell_area of the image."""
    if x.size == 0:
        raise ValueError("empty silhouette: no sample hits the sphere")
    xc, yc = float(x.mean()), float(y.mean())
    dx, dy = x - xc, y - yc
    return Moments(
        float(x.size * cell_area), xc, yc,
        float(np.mean(dx * dx)), float(np.mean(dx * dy)), float(np.mean(dy * dy)),
    )


def _ray_hits_sphere(x, y, center, radius) -> np.ndarray:
    """Whether the ray t (x, y, 1), t > 0, meets the ball |P - o| <= r (ray/sphere quadratic).

    |t d - o|^2 = r^2  <=>  a t^2 - 2 b t + c = 0 with a = |d|^2, b = d.o, c = |o|^2 - r^2; the
    ray hits iff the discriminant b^2 - a c >= 0 and the larger root (b + sqrt(.))/a is > 0.
    """
    x0, y0, z0 = (float(c) for c in center)
    r = float(radius)
    a = x * x + y * y + 1.0
    b = x * x0 + y * y0 + z0
    c = x0 * x0 + y0 * y0 + z0 * z0 - r * r
    disc = b * b - a * c
    return (disc >= 0.0) & (b + np.sqrt(np.maximum(disc, 0.0)) > 0.0)


def raycast_sphere_mask(K, width: int, height: int, center, radius, supersample: int = 1) -> np.ndarray:
    """Boolean silhouette (height*s, width*s) of a camera-frame ball, one ray per (sub)pixel centre.

    With s = supersample each pixel is split into s x s sub-pixels whose centres are at
    ((k + 0.5)/s, (l + 0.5)/s) pixels; s = 1 gives the (height, width) mask of pixel centres
    (i + 0.5, j + 0.5). Pass the same s to ``mask_moments``.
    """
    s = int(supersample)
    u = (np.arange(width * s) + 0.5) / s
    v = (np.arange(height * s) + 0.5) / s
    x, y = _rays_from_pixels(K, u[None, :], v[:, None])
    return _ray_hits_sphere(x, np.broadcast_to(y, x.shape), center, radius)


def mask_moments(mask: np.ndarray, K, supersample: int = 1) -> Moments:
    """Moments (normalized coordinates) of a binary mask from pixel sums, eqs (5)-(6) with I = 1.

    Each (sub)pixel centre is mapped to normalized coordinates with K^-1 and carries the
    normalized area 1 / (s^2 fx fy); centroid and n_ij are means over the hit pixels.
    """
    s = int(supersample)
    K = np.asarray(K, dtype=float)
    rows, cols = np.nonzero(mask)
    x, y = _rays_from_pixels(K, (cols + 0.5) / s, (rows + 0.5) / s)
    return _moments_of_samples(x, y, 1.0 / (s * s * K[0, 0] * K[1, 1]))


def _silhouette_conic(center, radius) -> np.ndarray:
    """C (3, 3) with d^T C d >= 0 <=> the line along d touches the ball: C = o o^T - (|o|^2 - r^2) I.

    This is the discriminant b^2 - a c of the ray/sphere quadratic written as a quadratic form.
    """
    o = np.asarray(center, dtype=float)
    return np.outer(o, o) - (o @ o - float(radius) ** 2) * np.eye(3)


def _silhouette_range(C: np.ndarray, axis: int) -> tuple[float, float]:
    """Range of x (axis 0) or y (axis 1) over {(x, y): (x, y, 1) C (x, y, 1)^T >= 0}.

    For a fixed x the condition is a quadratic in y whose discriminant is itself a quadratic in
    x; its roots are the extreme columns (and symmetrically for rows).
    """
    i, j = (0, 1) if axis == 0 else (1, 0)
    alpha = C[i, j] ** 2 - C[j, j] * C[i, i]
    beta = C[i, j] * C[j, 2] - C[j, j] * C[i, 2]
    gamma = C[j, 2] ** 2 - C[j, j] * C[2, 2]
    root = np.sqrt(beta * beta - alpha * gamma)
    lo, hi = sorted(((-beta - root) / alpha, (-beta + root) / alpha))
    return float(lo), float(hi)


def raster_moments(center, radius, n: int = 2000) -> Moments:
    """Moments of a ball's silhouette rasterised on an n x n grid in normalized coordinates.

    The grid covers the silhouette's bounding box (from ``_silhouette_range``) padded by 2 %,
    one ray per cell centre; typical relative error 1e-5 for n = 2000 (boundary cells).
    """
    C = _silhouette_conic(center, radius)
    (x_lo, x_hi), (y_lo, y_hi) = _silhouette_range(C, 0), _silhouette_range(C, 1)
    px, py = 0.02 * (x_hi - x_lo), 0.02 * (y_hi - y_lo)
    hx = (x_hi - x_lo + 2 * px) / n
    hy = (y_hi - y_lo + 2 * py) / n
    xs = x_lo - px + (np.arange(n) + 0.5) * hx
    ys = y_lo - py + (np.arange(n) + 0.5) * hy
    hit = _ray_hits_sphere(xs[None, :], ys[:, None], center, radius)
    rows, cols = np.nonzero(hit)
    return _moments_of_samples(xs[cols], ys[rows], hx * hy)


@lru_cache(maxsize=8)
def _gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [-1, 1] (cached: computing them costs ~2 ms)."""
    return np.polynomial.legendre.leggauss(n)


def silhouette_moments(center, radius, nodes: int = 64) -> Moments:
    """Moments of a ball's silhouette by exact column intervals and Gauss-Legendre quadrature.

    For each column x the hit rows form the interval between the two roots of the ray/sphere
    discriminant (a quadratic in y), so the y-integrals are exact polynomials of the roots. The
    x-integral uses x = xm + h cos(theta), theta in [0, pi], which makes the integrand smooth at
    the extreme columns, so Gauss-Legendre converges spectrally (~1e-14 relative at 64 nodes).
    No ellipse formula is used.
    """
    C = _silhouette_conic(center, radius)
    x_lo, x_hi = _silhouette_range(C, 0)
    xm, hw = 0.5 * (x_lo + x_hi), 0.5 * (x_hi - x_lo)
    t, w = _gauss_legendre(int(nodes))
    theta = 0.5 * np.pi * (t + 1.0)
    x = xm + hw * np.cos(theta)
    wx = 0.5 * np.pi * w * hw * np.sin(theta)  # dx = hw sin(theta) dtheta
    # Rows hit in column x: C11 y^2 + 2 (C01 x + C12) y + (C00 x^2 + 2 C02 x + C22) >= 0, C11 < 0.
    a = C[1, 1]
    b = C[0, 1] * x + C[1, 2]
    c = C[0, 0] * x * x + 2.0 * C[0, 2] * x + C[2, 2]
    root = np.sqrt(np.maximum(b * b - a * c, 0.0))
    y1, y2 = np.sort(np.stack([(-b - root) / a, (-b + root) / a]), axis=0)
    # The cone's other nappe (rays meeting the ball at t < 0) never reaches z = 1 when z0 > r;
    # check it instead of assuming it: the ray through the middle of the region must hit at t > 0.
    k = len(x) // 2
    if not np.asarray(center, dtype=float) @ [x[k], 0.5 * (y1[k] + y2[k]), 1.0] > 0:
        raise ValueError("the silhouette conic on z = 1 belongs to rays behind the camera")
    length = y2 - y1
    area = float(wx @ length)
    xc = float(wx @ (x * length)) / area
    yc = float(wx @ (0.5 * (y2 * y2 - y1 * y1))) / area
    dx, e1, e2 = x - xc, y1 - yc, y2 - yc
    n20 = float(wx @ (dx * dx * length)) / area
    n11 = float(wx @ (dx * 0.5 * (e2 * e2 - e1 * e1))) / area
    n02 = float(wx @ ((e2**3 - e1**3) / 3.0)) / area
    return Moments(area, xc, yc, n20, n11, n02)


# --- points and rigid motion ------------------------------------------------------------------

def project_point_pixel(K, P) -> np.ndarray:
    """Pixel (u, v) of camera-frame points P, shape (3,) or (n, 3): (K P)[:2] / (K P)[2]."""
    p = np.asarray(P, dtype=float) @ np.asarray(K, dtype=float).T
    return p[..., :2] / p[..., 2:3]


def se3_exp(twist, h: float) -> np.ndarray:
    """(4, 4) expm(h [xi]) for the twist xi = (v, w): the camera displacement after time h."""
    xi = np.asarray(twist, dtype=float).reshape(6) * h
    X = np.zeros((4, 4))
    X[:3, :3], X[:3, 3] = _skew(xi[3:]), xi[:3]
    return scipy.linalg.expm(X)


def moved_point(P, twist, h: float) -> np.ndarray:
    """Camera-frame coordinates of static points P, (3,) or (n, 3), after the camera moved with
    twist for time h.

    The new camera pose is T0 expm(h [xi]), so P' = expm(-h [xi]) P; d/dh at 0 is -v - w x P.
    """
    T = se3_exp(twist, -h)
    return np.asarray(P, dtype=float) @ T[:3, :3].T + T[:3, 3]


def numeric_interaction(
    feature: Callable[[np.ndarray], np.ndarray], P, rel_step: float = 1e-3
) -> np.ndarray:
    """(m, 6) interaction matrix ds/dxi of feature(P) by central differences of exact motion.

    P is one camera-frame point (3,) or several (n, 3) moved together (a stacked target).
    Column j moves the camera along the unit twist e_j by +-h (h = rel_step max|P| for the
    translations, rel_step rad for the rotations) and differences the feature of the moved
    point(s); Richardson extrapolation of steps h and h/2 makes the error O(h^4).
    """
    P = np.asarray(P, dtype=float)
    length = float(np.max(np.linalg.norm(np.atleast_2d(P), axis=1)))
    cols = []
    for j in range(6):
        e = np.zeros(6)
        e[j] = 1.0
        h = rel_step * (length if j < 3 else 1.0)

        def central(step):
            f_plus = np.asarray(feature(moved_point(P, e, step)), dtype=float)
            f_minus = np.asarray(feature(moved_point(P, e, -step)), dtype=float)
            return (f_plus - f_minus) / (2.0 * step)

        cols.append((4.0 * central(h / 2.0) - central(h)) / 3.0)
    return np.column_stack(cols)


# --- closed forms of docs/math.md §7 (a second derivation) -----------------------------------------

def point_interaction_closed_form(P) -> np.ndarray:
    """(2, 6) point interaction matrix of docs/math.md §7, normalized coordinates."""
    X, Y, Z = np.asarray(P, dtype=float)
    x, y = X / Z, Y / Z
    return np.array([
        [-1.0 / Z, 0.0, x / Z, x * y, -(1.0 + x * x), y],
        [0.0, -1.0 / Z, y / Z, 1.0 + y * y, -x * y, -x],
    ])


def sphere_interaction_closed_form(center, radius, moments: Moments | None = None) -> np.ndarray:
    """(3, 6) interaction matrix of [xc, yc, s3]: Chaumette's ellipse rows with mu := M = 4n.

    docs/math.md §7: the limb plane is 1/Z = aX + bY + c with (a, b, c) = o / (|o|^2 - r^2); the
    centroid rows are the ellipse matrix of Chaumette (2004) with its 4 n_ij written as M_ij,
    and L_s3 = (L_M20 + L_M02)/2 with the rows printed there. The moments default to the
    quadrature oracle ``silhouette_moments``, so nothing here uses vsplan's formulas.
    """
    o = np.asarray(center, dtype=float)
    m = silhouette_moments(o, radius) if moments is None else moments
    a, b, c = o / (o @ o - float(radius) ** 2)
    X, Y = m.xc, m.yc
    M20, M11, M02 = 4.0 * m.n20, 4.0 * m.n11, 4.0 * m.n02
    iz = a * X + b * Y + c  # 1 / z_bar
    L_x = [-iz, 0.0, X * iz + a * M20 + b * M11, X * Y + M11, -(1.0 + X * X + M20), Y]
    L_y = [0.0, -iz, Y * iz + a * M11 + b * M02, 1.0 + Y * Y + M02, -X * Y - M11, -X]
    L_M20 = [-2 * (a * M20 + b * M11), 0.0, 2 * ((iz + a * X) * M20 + b * X * M11),
             2 * (Y * M20 + X * M11), -4 * X * M20, 2 * M11]
    L_M02 = [0.0, -2 * (a * M11 + b * M02), 2 * ((iz + b * Y) * M02 + a * Y * M11),
             4 * Y * M02, -2 * (Y * M11 + X * M02), -2 * M11]
    L_s3 = 0.5 * (np.array(L_M20) + np.array(L_M02))
    return np.array([L_x, L_y, L_s3])


# --- field of view ------------------------------------------------------------------------------

def sphere_pixel_extremes(K, centers, radii, samples: int = 64, rounds: int = 14) -> np.ndarray:
    """(n, 4) exact [u_min, u_max, v_min, v_max] (pixels) of the images of camera-frame balls.

    The silhouette's boundary is the image of the limb circle (tangent points P with
    |P - o| = r and P.(P - o) = 0: centre o (1 - r^2/|o|^2), radius r sqrt(|o|^2 - r^2)/|o|, in
    the plane normal to o), and u, v are linear in normalized coordinates, so their extremes
    over the (convex) silhouette are extremes along that circle. Each extreme is found by
    ``samples`` samples of the circle angle, then ``rounds`` bracket refinements (17 samples,
    bracket / 8 each), vectorised over the balls; the angle ends within ~1e-13 rad.
    Requires every ball entirely in front of the camera (z0 > r).
    """
    K = np.asarray(K, dtype=float)
    o = np.atleast_2d(np.asarray(centers, dtype=float))
    r = np.broadcast_to(np.asarray(radii, dtype=float), (o.shape[0],))
    if np.any(o[:, 2] <= r):
        raise ValueError("sphere_pixel_extremes needs balls in front of the camera (z0 > r)")
    oo = np.einsum("ij,ij->i", o, o)
    c_l = o * (1.0 - r * r / oo)[:, None]
    rho = r * np.sqrt(oo - r * r) / np.sqrt(oo)
    n = o / np.sqrt(oo)[:, None]
    # e1 = normalize(n x a) for an axis a not parallel to n, e2 = n x e1.
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)

    def pixels(theta):  # theta (n, m) -> u, v (n, m)
        P = (c_l[:, None, :] + rho[:, None, None]
             * (np.cos(theta)[..., None] * e1[:, None, :] + np.sin(theta)[..., None] * e2[:, None, :]))
        p = P @ K.T
        return p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]

    out = np.empty((o.shape[0], 4))
    rows = np.arange(o.shape[0])
    for k, (coord, sign) in enumerate([(0, -1.0), (0, 1.0), (1, -1.0), (1, 1.0)]):
        theta = np.broadcast_to(np.linspace(0.0, 2 * np.pi, samples, endpoint=False), (o.shape[0], samples))
        half = 2 * np.pi / samples
        for _ in range(rounds + 1):
            f = sign * pixels(theta)[coord]
            best = theta[rows, np.argmax(f, axis=1)]
            theta = best[:, None] + np.linspace(-half, half, 17)[None, :]
            half /= 8.0
        out[:, k] = pixels(best[:, None])[coord][:, 0]
    return out


def sphere_surface_pixels(K, center, radius, n: int = 20000, seed: int = 0) -> np.ndarray:
    """(n, 2) pixels of random points on a camera-frame sphere's surface (a cruder FOV oracle)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return project_point_pixel(K, np.asarray(center, dtype=float) + float(radius) * d)
