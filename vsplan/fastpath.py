"""Numpy twins of the simulator's per-step formulas, for closed-loop runs at kHz rates.

The noisy analytic measurement (``imaging.measure``), the interaction matrix
(``target.interaction_from_centers``), the pixel weighting (``imaging.pixel_error_matrix``),
the control law (``servo.control_twist``) and the SE(3) step (``geometry.integrate_twist``),
computed with plain floats per entity and one vectorised pass over all boundary points.
Nothing here is a new formula: each function names the one it mirrors (docs/math.md §1, §7,
§8), and ``tests/test_fastpath.py`` holds every twin equal to its original, as docs/design.md
§2 requires of a numeric twin. Inputs are trusted (the simulator validated the scenario once);
frames and units are those of the originals: camera-frame centres (n, 3), normalized image
coordinates, pixels of K. Measured rates: docs/performance.md (closed-loop simulator).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from .camera import check_intrinsics
from .target import Target

try:  # numpy.linalg.solve's own kernel (LAPACK gesv), without its ~6 us of checks per call
    from numpy.linalg import _umath_linalg

    _SOLVE1 = _umath_linalg.solve1
except (ImportError, AttributeError):  # another numpy layout (tests set it None too)
    _SOLVE1 = None


# --- features and interaction matrices (docs/math.md §1, §7) ----------------------------------------

def interaction_matrix(target_radii, n_spheres: int, C: np.ndarray) -> np.ndarray:
    """(m, 6) stacked interaction matrix L = ds/dc [-I, [c]x] (docs/math.md §7) for the twist (v, w).

    Twin of ``target.interaction_from_centers`` (which takes ds/dc by CasADi AD of
    ``features.sphere_feature_expr`` / ``point_feature_expr``). target_radii: (n,) radii in
    entity order (spheres first, 0 for points); C: (n, 3) camera-frame centres. A row
    j^T [c]x of the angular block is (j x c)^T. Plain floats: a few entities per step.
    """
    rows = []
    for i, (x0, y0, z0) in enumerate(C.tolist()):
        if i < n_spheres:
            # xc = x0 z0 / D, yc = y0 z0 / D, s3 = r^2 (x0^2 + y0^2 + 2 D) / (2 D^2), D = z0^2 - r^2
            r2 = float(target_radii[i]) ** 2
            D = z0 * z0 - r2
            iD = 1.0 / D
            iD2 = iD * iD
            jac = ((z0 * iD, 0.0, -x0 * (z0 * z0 + r2) * iD2),
                   (0.0, z0 * iD, -y0 * (z0 * z0 + r2) * iD2),
                   (r2 * x0 * iD2, r2 * y0 * iD2, -2.0 * z0 * r2 * (x0 * x0 + y0 * y0 + D) * iD2 * iD))
        else:
            iZ = 1.0 / z0
            jac = ((iZ, 0.0, -x0 * iZ * iZ), (0.0, iZ, -y0 * iZ * iZ))
        for j0, j1, j2 in jac:
            rows.append((-j0, -j1, -j2, j1 * z0 - j2 * y0, j2 * x0 - j0 * z0, j0 * y0 - j1 * x0))
    return np.array(rows, dtype=float).reshape(-1, 6)


# --- rigid motion (geometry.motion_from_twist, exact on SE(3)) ---------------------------------

def se3_step(R: np.ndarray, t: np.ndarray, twist: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(R', t') after moving for dt with the constant camera-frame twist (v, w).

    Twin of ``geometry.integrate_twist`` (Rodrigues and the SE(3) left Jacobian V, with the
    same series below |w dt| = 1e-6); R camera->parent, t camera centre (length).
    """
    v0, v1, v2, w0, w1, w2 = [a * dt for a in np.asarray(twist, dtype=float).tolist()]
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    theta = math.sqrt(th2)
    W = np.array([[0.0, -w2, w1], [w2, 0.0, -w0], [-w1, w0, 0.0]])
    W2 = W @ W
    if theta < 1e-6:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
        c, d = 0.5, 1.0 / 6.0
    else:
        s, co = math.sin(theta), math.cos(theta)
        a, b = s / theta, (1.0 - co) / th2
        c, d = b, (theta - s) / (th2 * theta)
    # I + a W + b W^2 element by element in floats (the same operations as numpy's a * W + b * W2
    # then + I; the products W W, W v stay numpy's: BLAS rounds them its own way)
    (q00, q01, q02), (q10, q11, q12), (q20, q21, q22) = W2.tolist()
    dR = np.array([[b * q00 + 1.0, a * -w2 + b * q01, a * w1 + b * q02],
                   [a * w2 + b * q10, b * q11 + 1.0, a * -w0 + b * q12],
                   [a * -w1 + b * q20, a * w0 + b * q21, b * q22 + 1.0]])
    v = np.array([v0, v1, v2])
    Vv = v + c * (W @ v) + d * (W2 @ v)
    return R @ dR, t + R @ Vv


# --- the control law (servo.control_twist) -----------------------------------------------------

def weighted_twist(e: np.ndarray, L: np.ndarray, G: np.ndarray, gain: float,
                   ds_ref_dt: np.ndarray | None = None) -> np.ndarray:
    """-gain L^+ e + L^+ ds_ref/dt with L^+ := (G L)^+ G (servo.control_twist, eq 28).

    e = s - s_ref (m,). For full column rank (G L)^+ b is the least-squares solution; it is
    computed from the normal equations with one step of iterative refinement (accurate to
    ~cond(G L) eps, like the SVD of pinv) at a tenth of pinv's cost.
    """
    A = G @ L
    rhs = -gain * e if ds_ref_dt is None else ds_ref_dt - gain * e
    b = G @ rhs
    At = A.T
    M = At @ A
    if _SOLVE1 is not None:
        try:
            with np.errstate(invalid="ignore"):  # a singular M gives nan here, and then:
                x = _SOLVE1(M, At @ b, signature="dd->d")
                x = x + _SOLVE1(M, At @ (b - A @ x), signature="dd->d")
        except (TypeError, ValueError):  # a private kernel whose call changed: numpy's own
            x = np.full(M.shape[0], np.nan)
        if np.isfinite(x).all():
            return x
        # np.linalg.solve says why (LinAlgError: Singular matrix)
    x = np.linalg.solve(M, At @ b)
    return x + np.linalg.solve(M, At @ (b - A @ x))


# --- the analytic measurement model (imaging.measure, model "analytic") -----------------------

@dataclass(frozen=True)
class _Layout:
    """Index arrays for one tuple of boundary sizes (n_0, ..., n_k-1) of the spheres."""

    counts: tuple  # (k) boundary vertices of each sphere
    cos: np.ndarray  # (T,) cos(theta) of every sphere's boundary, concatenated
    sin: np.ndarray
    boundary: np.ndarray  # (2, T) int: the draws that are the (x, y) offsets of each vertex
    nxt: np.ndarray  # (T,) index of the next vertex of the same polygon
    starts: np.ndarray  # (k,) first vertex of each polygon
    offsets: list  # (k) positions of the centroid offsets in the draw vector
    points: list  # (n_points) positions of the point offsets
    factor: list  # (k) regular polygon factor (2 + cos(2 pi / n)) / 3
    total: int  # number of draws


@lru_cache(maxsize=512)
def _ring(n: int) -> tuple[np.ndarray, np.ndarray]:
    """cos, sin of the n boundary parameters, as imaging.ellipse_boundary draws them."""
    theta = 2.0 * np.pi * np.arange(n) / n
    ring = np.cos(theta), np.sin(theta)
    for a in ring:
        a.flags.writeable = False  # shared by every run (the cache)
    return ring


# bounded: a layout is ~0.1 MB, and a long campaign meets many boundary sizes
@lru_cache(maxsize=512)
def _layout(counts: tuple, n_points: int) -> _Layout:
    """The draw layout of imaging.measure: per sphere a centroid offset (2) and its boundary
    (n, 2), then per point (2). Cached across runs: the sizes recur."""
    starts, offsets, draws, vertices = [], [], 0, 0
    for n in counts:
        starts.append(vertices)
        offsets.append(draws)
        draws += 2 + 2 * n
        vertices += n
    boundary = np.concatenate([np.arange(o + 2, o + 2 + 2 * n).reshape(n, 2)
                               for o, n in zip(offsets, counts)]).T if counts else np.zeros((2, 0), int)
    nxt = np.arange(1, vertices + 1)
    nxt[[s + n - 1 for s, n in zip(starts, counts)]] = starts  # the last vertex closes its polygon
    rings = [_ring(n) for n in counts]
    one = len(rings) == 1
    for a in (boundary, nxt):
        a.flags.writeable = False  # shared by every run (the cache)
    return _Layout(
        counts=tuple(counts),
        cos=rings[0][0] if one else np.concatenate([c for c, _ in rings]) if rings else np.zeros(0),
        sin=rings[0][1] if one else np.concatenate([s for _, s in rings]) if rings else np.zeros(0),
        boundary=boundary, nxt=nxt, starts=np.array(starts, dtype=int), offsets=offsets,
        points=[draws + 2 * j for j in range(n_points)],
        factor=((2.0 + np.cos(2.0 * np.pi / np.array(counts, dtype=int))) / 3.0).tolist(),
        total=draws + 2 * n_points,
    )


@dataclass(frozen=True)
class AnalyticMeasurer:
    """imaging.measure(target, camera, K_estimated, pose, noise, rng, "analytic") for one scene.

    Built once per simulation (validation done here, not per step); ``measure`` takes the
    camera-frame centres and draws the noise from rng in exactly the order ``imaging.measure``
    does (per sphere: centroid offset (2), boundary (n, 2); per point (2)), in one call.
    Per-sphere quantities are plain Python floats (a handful of spheres: cheaper than numpy
    calls); the boundary polygons of all spheres are processed as one array.
    """

    target: Target
    K: np.ndarray
    K_estimated: np.ndarray
    std_px: float = 0.0
    clip_px: float = 1.0
    boundary_spacing_px: float = 1.0
    _k: tuple = field(default=(), init=False, repr=False, compare=False)  # K, K_est as floats

    def __post_init__(self):
        K, Ke = check_intrinsics(self.K), check_intrinsics(self.K_estimated)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "K_estimated", Ke)
        # inv(A_est) = [[ia, ib], [0, id]], A_est = K_estimated[:2, :2]
        object.__setattr__(self, "_k", tuple(float(v) for v in (
            K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2],
            1.0 / Ke[0, 0], -Ke[0, 1] / (Ke[0, 0] * Ke[1, 1]), 1.0 / Ke[1, 1], Ke[0, 2], Ke[1, 2])))
        if self.std_px < 0 or self.clip_px < 0:
            raise ValueError(f"noise std_px and clip_px must be >= 0, got {self.std_px}, {self.clip_px}")

    @property
    def noisy(self) -> bool:
        return self.std_px > 0

    def measure(self, C: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Stacked measured features (normalized with K_estimated) for camera-frame centres C (n, 3).

        C must be in front of the camera (z > radius), as the simulator checks before measuring.
        """
        tgt = self.target
        ns = len(tgt.spheres)
        fx, sk, cu, fy, cv, ia, ib, id_, ecu, ecv = self._k
        rows = C.tolist()
        out = []
        # Spheres: the exact pixel ellipse, centroid (u, v) and moments N = A N_n A^T
        # (sphere_ellipses, docs/math.md §1, imaging.pixel_ellipse_from_normalized).
        ell = []
        for i in range(ns):
            x0, y0, z0 = rows[i]
            r = tgt.spheres[i].radius
            D = z0 * z0 - r * r
            k = r * r / (4.0 * D * D)
            xc, yc = x0 * z0 / D, y0 * z0 / D
            n20, n11, n02 = k * (x0 * x0 + D), k * x0 * y0, k * (y0 * y0 + D)
            ell.append([fx * xc + sk * yc + cu, fy * yc + cv,
                        fx * fx * n20 + 2.0 * fx * sk * n11 + sk * sk * n02,
                        (fx * n11 + sk * n02) * fy, fy * fy * n02])
        z = None
        if self.noisy:
            if rng is None:
                raise ValueError("rng is required when noise.std_px > 0")
            spacing = self.boundary_spacing_px
            # n boundary samples ~1 px apart along the RMS semi-axis (imaging._analytic_sphere)
            lay = _layout(tuple(max(16, math.ceil(2.0 * math.pi * math.sqrt(2.0 * (e[2] + e[4]))
                                                  / spacing)) for e in ell), len(rows) - ns)
            z = rng.normal(0.0, self.std_px, lay.total)
            np.minimum(np.maximum(z, -self.clip_px, out=z), self.clip_px, out=z)  # np.clip
            if ns:
                # Boundary points relative to the centre (central moments do not depend on
                # it): (cos, sin) L^T with L L^T = 4 N (Cholesky), plus the edge noise.
                Ls = []
                for e in ell:
                    l11 = math.sqrt(4.0 * e[2])
                    l21 = 4.0 * e[3] / l11
                    Ls.append((l11, l21, math.sqrt(4.0 * e[4] - l21 * l21)))
                # each sphere's L per vertex (one sphere: its three numbers)
                Lr = np.repeat(np.array(Ls).T, lay.counts, axis=1) if ns > 1 else Ls[0]
                P = z[lay.boundary]  # (2, T) edge noise, then + (cos, sin) L^T
                P[0] += Lr[0] * lay.cos
                P[1] += Lr[1] * lay.cos
                P[1] += Lr[2] * lay.sin
                P1 = np.take(P, lay.nxt, axis=1)
                S = P + P1
                cr = P[0] * P1[1] - P1[0] * P[1]
                F = np.empty((6, P.shape[1]))
                F[0] = cr
                np.multiply(S, cr, out=F[1:3])
                np.multiply(P * S + P1 * P1, cr, out=F[3:5])
                np.multiply(S[0] * S[1] + P[0] * P[1] + P1[0] * P1[1], cr, out=F[5])
                # Green's theorem sums of imaging.polygon_moments, one polygon per sphere.
                sums = np.add.reduceat(F, lay.starts, axis=1).T.tolist()
                for i, (e, q, f, o) in enumerate(zip(ell, sums, lay.factor, lay.offsets)):
                    a = 0.5 * q[0]
                    mx, my = q[1] / (6.0 * a), q[2] / (6.0 * a)
                    e[2] = (q[3] / (12.0 * a) - mx * mx) / f
                    e[4] = (q[4] / (12.0 * a) - my * my) / f
                    e[3] = (q[5] / (24.0 * a) - mx * my) / f
                    e[0] += float(z[o])  # Python floats from here: cheaper scalar arithmetic
                    e[1] += float(z[o + 1])
        # Normalize with K_estimated: p_n = A^-1 (p - c), N_n = A^-1 N A^-T (docs/math.md §8);
        # s3 = 2 tr(N_n) (imaging.sphere_feature_from_moments).
        for u, v, N00, N01, N11 in ell:
            out += [ia * (u - ecu) + ib * (v - ecv), id_ * (v - ecv),
                    2.0 * (ia * ia * N00 + 2.0 * ia * ib * N01 + ib * ib * N11 + id_ * id_ * N11)]
        # Points: pixel by K (camera.project_points), noise, normalized with K_estimated.
        for j in range(ns, len(rows)):
            X, Y, Z = rows[j]
            x, y = X / Z, Y / Z
            pu, pv = fx * x + sk * y + cu, fy * y + cv
            if z is not None:
                o = lay.points[j - ns]
                pu, pv = pu + float(z[o]), pv + float(z[o + 1])
            out += [ia * (pu - ecu) + ib * (pv - ecv), id_ * (pv - ecv)]
        return np.array(out, dtype=float)


def pixel_weights(base: np.ndarray, size_rows: np.ndarray, f: float, s: np.ndarray) -> np.ndarray:
    """imaging.pixel_error_matrix for features s: the constant blocks `base` (m, m) with the
    sphere-size entries f / (2 sqrt(s3)) on the diagonal rows `size_rows`."""
    G = base.copy()
    G[size_rows, size_rows] = f / (2.0 * np.sqrt(np.maximum(s[size_rows], 1e-300)))
    return G
