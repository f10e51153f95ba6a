"""Image simulation: the features a camera measures at a pose (docs/design.md §1, §3).

Pixels are made with the **true** intrinsics K and the true geometry, then normalized with
**K_estimated**: this is where calibration error enters. The output is the stacked feature
vector in the order of ``Target.entities`` (spheres [xc, yc, s3], then points [x, y]), in
normalized coordinates, the vector ``vsplan.target.features_at`` gives for a model pose.
Measurement models (``MODELS``): ``analytic`` (the exact ellipse of docs/math.md §1 plus
centroid and boundary-point noise) and ``rendered`` (binary silhouettes, moments by pixel sums
with I = 1, docs/math.md §8). Noise: ``Noise(std_px, clip_px)``, a Gaussian offset per pixel
coordinate clipped to [-clip_px, clip_px]. Pixel/normalized ellipse maps: docs/math.md §8.
How each model works and what it leaves out: docs/design.md §10.
"""

from __future__ import annotations

import math

import numpy as np

from . import features
from .camera import (Camera, check_intrinsics, intrinsics_vector, normalized_from_pixel,
                     pixel_function, project_points)
from .geometry import Pose, camera_from_parent
from .scenario import Noise, Scenario
from .target import Target

MODELS = ("analytic", "rendered")


# --- ellipse maps (docs/math.md §8: p_n = K^-1 p, M_n = A^-1 M_pix A^-T, A = K[:2, :2]) ----------

def pixel_ellipse_from_normalized(K, ellipse) -> tuple[np.ndarray, np.ndarray]:
    """Pixel centroid (2,) and moment matrix N_px = A N A^T (px^2) of a normalized ellipse.

    ellipse: [xc, yc, n20, n11, n02] (n = mu / area, normalized coordinates); A = K[:2, :2]
    (camera.pixel_ellipse_expr, skew included).
    """
    p = np.array(pixel_function(5)(intrinsics_vector(K), np.asarray(ellipse, float))).reshape(-1)
    return p[:2], np.array([[p[2], p[3]], [p[3], p[4]]])


def normalized_ellipse_from_pixel(K, center_px, N_px) -> tuple[np.ndarray, np.ndarray]:
    """Normalized centroid (2,) and moment matrix A^-1 N_px A^-T of a pixel ellipse, A = K[:2, :2]."""
    Ainv = np.linalg.inv(np.asarray(K, dtype=float)[:2, :2])
    return normalized_from_pixel(K, center_px), Ainv @ np.asarray(N_px, dtype=float) @ Ainv.T


def sphere_feature_from_moments(center, N) -> np.ndarray:
    """[xc, yc, s3] from a centroid (2,) and area-normalized moments N (2, 2), same units.

    s3 = (M20 + M02)/2 with M = 4 N (docs/math.md §1, the recommended size feature).
    """
    N = np.asarray(N, dtype=float)
    return np.array([center[0], center[1], 2.0 * (N[0, 0] + N[1, 1])])


def polygon_moments(P) -> tuple[float, np.ndarray, np.ndarray]:
    """Area, centroid (2,) and area-normalized central moments (2, 2) of a simple polygon.

    P: (n, 2) vertices in order (either orientation); Green's theorem (shoelace) formulas.
    """
    P = np.asarray(P, dtype=float)
    ref = P.mean(axis=0)  # work about an inner point to avoid cancellation
    x, y = (P - ref).T
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y1 - x1 * y
    a = 0.5 * cr.sum()
    cx = ((x + x1) * cr).sum() / (6.0 * a)
    cy = ((y + y1) * cr).sum() / (6.0 * a)
    ixx = ((x * x + x * x1 + x1 * x1) * cr).sum() / (12.0 * a)
    iyy = ((y * y + y * y1 + y1 * y1) * cr).sum() / (12.0 * a)
    ixy = ((x * y1 + 2.0 * x * y + 2.0 * x1 * y1 + x1 * y) * cr).sum() / (24.0 * a)
    N = np.array([[ixx - cx * cx, ixy - cx * cy], [ixy - cx * cy, iyy - cy * cy]])
    return abs(a), ref + np.array([cx, cy]), N


def _regular_polygon_factor(n: int) -> float:
    """Second moment of a regular n-gon inscribed in a circle over that of the disc.

    Boundary points at evenly spaced ellipse parameters form the affine image of a regular
    n-gon, whose moment tensor is isotropic: the polygon's N is exactly this factor times the
    ellipse's N, for any ellipse.
    """
    return (2.0 + np.cos(2.0 * np.pi / n)) / 3.0


def ellipse_boundary(center, N, n: int) -> np.ndarray:
    """(n, 2) points of the ellipse {(p - c)^T (4N)^-1 (p - c) = 1} at evenly spaced parameters."""
    theta = 2.0 * np.pi * np.arange(n) / n
    C = np.linalg.cholesky(4.0 * np.asarray(N, dtype=float))  # (4N) = C C^T, circle -> ellipse
    return np.asarray(center, dtype=float) + np.stack([np.cos(theta), np.sin(theta)], 1) @ C.T


def clipped_normal(rng: np.random.Generator, noise: Noise, size) -> np.ndarray:
    """Gaussian offsets N(0, std_px^2) clipped to [-clip_px, clip_px] (pixels)."""
    return np.clip(rng.normal(0.0, noise.std_px, size), -noise.clip_px, noise.clip_px)


def clipped_normal_std(noise: Noise) -> float:
    """Standard deviation (px) of one clipped_normal offset, in closed form.

    With a = clip/std: var = std^2 (erf(a/sqrt2) - 2 a phi(a)) + clip^2 erfc(a/sqrt2), the
    unclipped core plus the mass piled up at +-clip.
    """
    sd, c = float(noise.std_px), float(noise.clip_px)
    if sd == 0.0:
        return 0.0
    a = c / sd
    phi = math.exp(-0.5 * a * a) / math.sqrt(2.0 * math.pi)
    var = sd * sd * (math.erf(a / math.sqrt(2.0)) - 2.0 * a * phi) + c * c * math.erfc(a / math.sqrt(2.0))
    return math.sqrt(max(var, 0.0))


def pixel_error_matrix(target: Target, K_estimated, s) -> np.ndarray:
    """(m, m) W with W (s - s_ref) the feature error in pixels, for features s (normalized).

    Centroids and points: the linear part K[:2, :2] of K_estimated. Sphere size s3: the change
    of the RMS semi-axis sqrt(s3) in pixels, f d(sqrt s3) = f ds3 / (2 sqrt s3), with
    f = sqrt(fx fy) (exact for square pixels, a first-order pixel measure otherwise).
    """
    K = check_intrinsics(K_estimated)
    A = K[:2, :2]
    f = np.sqrt(K[0, 0] * K[1, 1])
    s = np.asarray(s, dtype=float)
    W = np.zeros((s.size, s.size))
    for e, sl in zip(target.entities, target.feature_slices()):
        i = sl.start
        W[i : i + 2, i : i + 2] = A
        if e.feature_size == 3:
            W[i + 2, i + 2] = f / (2.0 * np.sqrt(max(s[i + 2], 1e-300)))
    return W


# --- measurement -------------------------------------------------------------------------------

def _camera_centers(target: Target, pose: Pose) -> np.ndarray:
    """Camera-frame centres (n, 3); ValueError naming the entities not in front of the camera."""
    C = camera_from_parent(pose, target.centers)
    behind = [
        f"{lab} (z = {c[2]:.6g}, radius {e.radius:.6g})"
        for lab, c, e in zip(target.labels, C, target.entities)
        if not c[2] > e.radius
    ]
    if behind:
        raise ValueError(f"not in front of the camera: {', '.join(behind)}")
    return C


def _sphere_pixel_ellipse(K, c, r) -> tuple[np.ndarray, np.ndarray]:
    ellipse = np.array(features.function("sphere_ellipse")(c, r)).reshape(-1)
    return pixel_ellipse_from_normalized(K, ellipse)


def _analytic_sphere(K, c, r, noise, rng, spacing_px) -> np.ndarray:
    center, N = _sphere_pixel_ellipse(K, c, r)
    if noise is not None and noise.std_px > 0:
        rms = np.sqrt(2.0 * np.trace(N))  # RMS semi-axis sqrt((A^2 + B^2)/2) in pixels
        n = max(16, int(np.ceil(2.0 * np.pi * rms / spacing_px)))
        offset = clipped_normal(rng, noise, 2)
        boundary = ellipse_boundary(center, N, n) + clipped_normal(rng, noise, (n, 2))
        N = polygon_moments(boundary)[2] / _regular_polygon_factor(n)
        center = center + offset
    return _stack_ellipse(center, N)


def _stack_ellipse(center, N) -> np.ndarray:
    return np.array([center[0], center[1], N[0, 0], N[0, 1], N[1, 1]])


def _rendered_sphere(camera: Camera, c, r, noise, rng, label) -> np.ndarray:
    center, N = _sphere_pixel_ellipse(camera.K, c, r)
    if noise is not None and noise.std_px > 0:
        center = center + clipped_normal(rng, noise, 2)
    M = 4.0 * N  # ellipse {(p - c)^T M^-1 (p - c) <= 1}, half-widths sqrt(M_ii) (docs/math.md §2)
    half = np.sqrt(np.diag(M))
    lo = np.maximum(np.floor(center - half - 1.0), 0).astype(int)
    hi = np.minimum(np.ceil(center + half + 1.0), [camera.width, camera.height]).astype(int)
    if np.any(hi <= lo):
        raise ValueError(f"{label} covers no pixel of the {camera.width}x{camera.height} image")
    u = np.arange(lo[0], hi[0]) + 0.5 - center[0]
    v = np.arange(lo[1], hi[1]) + 0.5 - center[1]
    Q = np.linalg.inv(M)
    U, V = np.meshgrid(u, v, indexing="xy")
    inside = Q[0, 0] * U * U + 2.0 * Q[0, 1] * U * V + Q[1, 1] * V * V <= 1.0
    m00 = np.count_nonzero(inside)
    if m00 == 0:
        raise ValueError(f"{label} covers no pixel of the {camera.width}x{camera.height} image")
    du, dv = U[inside], V[inside]
    mu, mv = du.mean(), dv.mean()
    du, dv = du - mu, dv - mv
    N_px = np.array(
        [[(du * du).mean() + 1.0 / 12.0, (du * dv).mean()],
         [(du * dv).mean(), (dv * dv).mean() + 1.0 / 12.0]]
    )
    return _stack_ellipse(center + np.array([mu, mv]), N_px)


def measure(
    target: Target,
    camera: Camera,
    K_estimated,
    pose: Pose,
    noise: Noise | None = None,
    rng: np.random.Generator | None = None,
    model: str = "analytic",
    boundary_spacing_px: float = 1.0,
) -> np.ndarray:
    """Stacked measured features (normalized with K_estimated) of the target at a world pose.

    features_from_pixels(K_estimated, measure_pixels(...)); see measure_pixels for the rest.
    """
    K_est = check_intrinsics(K_estimated)
    px = measure_pixels(target, camera, pose, noise, rng, model, boundary_spacing_px)
    return features_from_pixels(target, K_est, px)


def measure_pixels(
    target: Target,
    camera: Camera,
    pose: Pose,
    noise: Noise | None = None,
    rng: np.random.Generator | None = None,
    model: str = "analytic",
    boundary_spacing_px: float = 1.0,
) -> np.ndarray:
    """Stacked pixel measurement of the target at a world pose (``Target.image_slices``).

    Spheres [u, v, N20, N11, N02] (centroid px, area-normalized moments px^2), points [u, v].
    camera: the true camera (K makes the pixels; width/height bound the rendered image).
    pose: true camera pose in the target's (world) frame. noise: None or std_px = 0 for none;
    otherwise rng is required (draws in entity order: sphere centroid, boundary; point).
    boundary_spacing_px: spacing of the noisy boundary samples of the analytic model.
    """
    if model not in MODELS:
        raise ValueError(f"measurement model must be one of {MODELS}, got {model!r}")
    noisy = noise is not None and noise.std_px > 0
    if noisy and rng is None:
        raise ValueError("rng is required when noise.std_px > 0")
    if noise is not None and (noise.std_px < 0 or noise.clip_px < 0):
        raise ValueError(f"noise std_px and clip_px must be >= 0, got {noise}")
    C = _camera_centers(target, pose)
    out = []
    for label, c, e in zip(target.labels, C, target.entities):
        if e.feature_size == 3:
            if model == "analytic":
                out.append(_analytic_sphere(camera.K, c, e.radius, noise, rng,
                                            boundary_spacing_px))
            else:
                out.append(_rendered_sphere(camera, c, e.radius, noise, rng, label))
        else:
            uv = project_points(camera.K, c)[0][0]
            if noisy:
                uv = uv + clipped_normal(rng, noise, 2)
            if model == "rendered":
                if not (0 <= uv[0] < camera.width and 0 <= uv[1] < camera.height):
                    raise ValueError(
                        f"{label} at pixel ({uv[0]:.1f}, {uv[1]:.1f}) is outside the "
                        f"{camera.width}x{camera.height} image"
                    )
                uv = np.floor(uv) + 0.5
            out.append(uv)
    return np.concatenate(out) if out else np.zeros(0)


def features_from_pixels(target: Target, K, px) -> np.ndarray:
    """Stacked normalized features (spheres [xc, yc, s3], points [x, y]) of a pixel measurement."""
    K = check_intrinsics(K)
    px = np.asarray(px, dtype=float)
    out = []
    for e, sl in zip(target.entities, target.image_slices()):
        p = px[sl]
        if e.image_size == 5:
            N = np.array([[p[2], p[3]], [p[3], p[4]]])
            out.append(sphere_feature_from_moments(*normalized_ellipse_from_pixel(K, p[:2], N)))
        else:
            out.append(normalized_from_pixel(K, p))
    return np.concatenate(out) if out else np.zeros(0)


# --- noise model of a pixel measurement (what the estimator weighs its residuals by) ------------

def _boundary_moment_covariance(center, N, n: int, var: float) -> tuple[np.ndarray, np.ndarray]:
    """First-order covariance of (centroid (2, 2), moments N20, N11, N02 (3, 3)) of the polygon
    through n boundary points of an ellipse, each moved by independent isotropic noise of
    variance var (px^2) per coordinate.

    Moving vertex k by d changes the integral of f over the polygon by f(p_k) m_k . d with
    m_k = rot90(p_{k+1} - p_{k-1}) / 2; the centroid and the area-normalized central moments
    are such integrals (f = p - c and (p - c)(p - c)^T - N) divided by the area.
    """
    P = ellipse_boundary(center, N, n)
    d = P - np.asarray(center, dtype=float)
    m2 = np.sum((np.roll(P, -1, axis=0) - np.roll(P, 1, axis=0)) ** 2, axis=1) / 4.0
    area = np.pi * np.sqrt(np.linalg.det(4.0 * np.asarray(N, dtype=float)))
    F = np.stack([d[:, 0] ** 2 - N[0, 0], d[:, 0] * d[:, 1] - N[0, 1], d[:, 1] ** 2 - N[1, 1]], 1)
    cov_c = var * (d * m2[:, None]).T @ d / area**2
    cov_n = var * (F * m2[:, None]).T @ F / area**2
    return cov_c, cov_n


def pixel_noise_covariance(target: Target, px, noise: Noise, model: str = "analytic",
                           boundary_spacing_px: float = 1.0) -> np.ndarray:
    """Covariance (block diagonal, px and px^2 units) of a measure_pixels output under noise.

    analytic: the centroid's own clipped offset, the moments of the polygon through the noisy
    boundary points (``_boundary_moment_covariance``, the same point count as measure_pixels),
    points the clipped offset. rendered: the clipped silhouette offset plus rasterisation,
    modelled as an independent boundary error of variance 1/12 px^2 per 1 px of boundary
    (the pixel-centre test), and points quantised to the pixel centre (+1/12 px^2).
    An approximation (first order, rasterisation errors are not independent); the weights of
    the joint estimate (docs/estimation.md).
    """
    if model not in MODELS:
        raise ValueError(f"measurement model must be one of {MODELS}, got {model!r}")
    px = np.asarray(px, dtype=float)
    var = clipped_normal_std(noise) ** 2
    cov = np.zeros((px.size, px.size))
    for e, sl in zip(target.entities, target.image_slices()):
        p, i = px[sl], sl.start
        if e.image_size == 2:
            cov[i:i + 2, i:i + 2] = np.eye(2) * (var + (1.0 / 12.0 if model == "rendered" else 0.0))
            continue
        N = np.array([[p[2], p[3]], [p[3], p[4]]])
        rms = np.sqrt(2.0 * np.trace(N))
        if model == "analytic":
            n = max(16, int(np.ceil(2.0 * np.pi * rms / boundary_spacing_px)))
            cov_c, cov_n = _boundary_moment_covariance(p[:2], N, n, var)
            cov_n = cov_n / _regular_polygon_factor(n) ** 2
            cov_c = np.eye(2) * var
        else:
            n = max(16, int(np.ceil(2.0 * np.pi * rms)))
            cov_c, cov_n = _boundary_moment_covariance(p[:2], N, n, 1.0 / 12.0)
            cov_c = cov_c + np.eye(2) * var
        cov[i:i + 2, i:i + 2] = cov_c
        cov[i + 2:i + 5, i + 2:i + 5] = cov_n
    return cov


def measure_exact(target: Target, K, K_estimated, pose: Pose) -> np.ndarray:
    """Noise-free analytic measurement: pixels by the true K, normalized with K_estimated."""
    K = check_intrinsics(K)
    return measure(target, Camera(K, 1, 1), K_estimated, pose, None, None, "analytic")


def measure_scenario(
    scenario: Scenario,
    pose: Pose,
    rng: np.random.Generator | None,
    model: str | None = None,
    noise: Noise | None = None,
) -> np.ndarray:
    """measure() with the scenario's true camera, K_estimated, noise and measurement model."""
    cam = scenario.camera
    return measure(
        scenario.target,
        cam.true,
        cam.K_estimated,
        pose,
        cam.noise if noise is None else noise,
        rng,
        scenario.estimation.measurement if model is None else model,
    )


def measure_scenario_pixels(scenario: Scenario, pose: Pose, rng: np.random.Generator | None,
                            model: str | None = None) -> np.ndarray:
    """measure_pixels() with the scenario's true camera, noise and measurement model."""
    return measure_pixels(scenario.target, scenario.camera.true, pose, scenario.camera.noise, rng,
                          scenario.estimation.measurement if model is None else model)
