"""Independent re-checks of planned paths, and the scenes the planner tests run on.

Two parts:

* **Oracles** (numpy/scipy only, nothing from ``vsplan``): rigid transforms written out, ray
  casting of sphere silhouettes (via ``oracles.raycast_sphere_mask``), plain perspective
  projection of points, exact pixel extremes (``oracles.sphere_pixel_extremes``), segment/ball
  distances, dense sampling of box surfaces, and the separating-plane clearance solved by
  SciPy's SLSQP (segments against boxes: ``visibility_oracle.segments_hit_box``). A plan is
  judged by these alone, so a test built on them does not compare ``vsplan.constraints`` with
  itself. The dense re-check
  of a planned path (``dense_shortfall``) covers every margin kind of the planner, obstacles
  included (``visibility_oracle``'s signed distances, ``hull_distance`` for viewing cones).
* **Scenes** (``vsplan`` dataclasses, no formulas): the paper's two scenes of docs/design.md §6 and
  seeded random scenes. The YAML files in ``scenarios/`` are used when they and
  ``vsplan.scenario.load_scenario`` exist, else the scenes are built here.

Raster tolerance (documented once): a pixel counts as hit when the ray through its centre meets
the ball. Hit centres lie inside the true silhouette, so the margin measured from hit centres is
>= the true margin and at most 1 px larger; asserting it >= the required margin therefore
catches every violation larger than 1 px and never fails a correct plan. Shared pixels are
likewise impossible when the viewing cones are disjoint, whatever the resolution.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.optimize
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from oracles import project_point_pixel, raycast_sphere_mask, sphere_pixel_extremes
from visibility_oracle import ball_signed_distance, box_signed_distance

ROOT = Path(__file__).resolve().parents[1]


# ==============================================================================================
# Oracles (no vsplan)
# ==============================================================================================

def compose(R0, t0, R, t) -> tuple[np.ndarray, np.ndarray]:
    """Pose (R, t) given in the frame of pose (R0, t0), expressed in (R0, t0)'s parent frame."""
    R0, t0 = np.asarray(R0, float), np.asarray(t0, float)
    return R0 @ np.asarray(R, float), R0 @ np.asarray(t, float) + t0


def in_frame(R, t, P) -> np.ndarray:
    """Coordinates R^T (P - t) of parent-frame points P (n, 3) in the frame of pose (R, t)."""
    return (np.atleast_2d(np.asarray(P, float)) - np.asarray(t, float)) @ np.asarray(R, float)


def segment_ball_distance(o, H) -> float:
    """Distance from the point o to the segment [0, H] (camera at the origin)."""
    o, H = np.asarray(o, float), np.asarray(H, float)
    s = np.clip(o @ H / (H @ H), 0.0, 1.0)
    return float(np.linalg.norm(o - s * H))


def ray_ball_distance(o, d) -> float:
    """Distance from the point o to the ray {s d, s >= 0} from the camera centre."""
    o, d = np.asarray(o, float), np.asarray(d, float)
    s = max(o @ d / (d @ d), 0.0)
    return float(np.linalg.norm(o - s * d))


def box_corners(center, size, R) -> np.ndarray:
    """(8, 3) corners of a box (centre, full side lengths, axes = columns of R)."""
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
    return np.asarray(center, float) + (signs * 0.5 * np.asarray(size, float)) @ np.asarray(R, float).T


def box_surface_samples(center, size, R, spacing: float) -> np.ndarray:
    """(m, 3) points on the surface of a box on a grid of at most `spacing` along each face.

    Any surface point is within spacing/sqrt(2) of a sample, so the sampled minimum distance
    d_s from an outside point satisfies d_true <= d_s <= d_true + spacing/sqrt(2).
    """
    half = 0.5 * np.asarray(size, float)
    pts = []
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        ua = np.linspace(-half[a], half[a], int(np.ceil(2 * half[a] / spacing)) + 1)
        ub = np.linspace(-half[b], half[b], int(np.ceil(2 * half[b] / spacing)) + 1)
        A, B = np.meshgrid(ua, ub, indexing="ij")
        for sign in (-1.0, 1.0):
            P = np.zeros((A.size, 3))
            P[:, axis], P[:, a], P[:, b] = sign * half[axis], A.ravel(), B.ravel()
            pts.append(P)
    local = np.vstack(pts)
    return np.asarray(center, float) + local @ np.asarray(R, float).T


def box_contains(points, center, size, R) -> np.ndarray:
    """Whether each point (n, 3) lies inside the closed box."""
    local = (np.atleast_2d(points) - np.asarray(center, float)) @ np.asarray(R, float)
    return np.all(np.abs(local) <= 0.5 * np.asarray(size, float), axis=1)


def sampled_box_distance(points, center, size, R, spacing: float = 0.05) -> np.ndarray:
    """Signed distance of points (n, 3) to a box surface by brute-force surface sampling.

    Outside: the nearest sample (an upper bound, within spacing/sqrt(2) of the truth);
    inside: minus the distance to the nearest sample.
    """
    return BoxSampler(center, size, R, spacing).distance(points)


def cone_gap_deg(o1, r1, o2, r2) -> float:
    """Angle between two viewing cones (deg): angle(o1, o2) - asin(r1/|o1|) - asin(r2/|o2|)."""
    o1, o2 = np.asarray(o1, float), np.asarray(o2, float)
    n1, n2 = np.linalg.norm(o1), np.linalg.norm(o2)
    ang = np.arctan2(np.linalg.norm(np.cross(o1, o2)), o1 @ o2)
    return float(np.degrees(ang - np.arcsin(min(r1 / n1, 1.0)) - np.arcsin(min(r2 / n2, 1.0))))


def pose_is_clear(K, width, height, centers, radii, image_px, occlusion_deg, clearance) -> bool:
    """Whether camera-frame balls (points: r = 0) are all inside the image by image_px (exact
    extremes), their viewing cones apart by occlusion_deg, and the camera clearance away."""
    C, r = np.atleast_2d(np.asarray(centers, float)), np.asarray(radii, float)
    if np.any(C[:, 2] <= r) or np.any((r > 0) & (np.linalg.norm(C, axis=1) - r < clearance)):
        return False
    e = sphere_pixel_extremes(K, C, np.maximum(r, 1e-12))
    if e[:, [0, 2]].min() < image_px or e[:, 1].max() > width - image_px or e[:, 3].max() > height - image_px:
        return False
    return all(cone_gap_deg(C[i], r[i], C[j], r[j]) >= occlusion_deg
               for i in range(len(C)) for j in range(i + 1, len(C)))


class BoxSampler:
    """A box obstacle sampled on its surface once, queried for many points (KD-tree)."""

    def __init__(self, center, size, R, spacing: float = 0.05):
        self.center, self.size, self.R = (np.asarray(a, float) for a in (center, size, R))
        self.spacing = spacing
        self.tree = cKDTree(box_surface_samples(self.center, self.size, self.R, spacing))

    def distance(self, points) -> np.ndarray:
        """Signed distance of points (n, 3) to the surface (outside: an upper bound within
        spacing/sqrt(2) of the truth)."""
        d, _ = self.tree.query(np.atleast_2d(points))
        return np.where(box_contains(points, self.center, self.size, self.R), -d, d)

    def sight_distance(self, apex, center, radius, steps: int = 2001) -> float:
        """Distance from the box to the viewing cone hull(apex, ball(center, radius)).

        The hull is the union over s in [0, 1] of balls B(apex + s (center - apex), s radius),
        so the distance is min over s of d_box(apex + s (center - apex)) - s radius: an upper
        bound from sampling the box and s (step 1/(steps-1)). The function of s is convex (a
        convex distance minus a linear term), so a coarse pass (201 values) then `steps`
        values around the coarse minimum find the same minimum as a full fine grid.
        """
        apex, center = np.asarray(apex, float), np.asarray(center, float)

        def phi(s):
            return self.distance(apex + s[:, None] * (center - apex)) - s * radius

        coarse = np.linspace(0.0, 1.0, 201)
        k = int(np.argmin(phi(coarse)))
        lo, hi = coarse[max(k - 2, 0)], coarse[min(k + 2, 200)]
        fine = np.linspace(lo, hi, max(int((hi - lo) * (steps - 1)) + 1, 2))
        return float(min(phi(fine).min(), phi(coarse).min()))


def separating_plane_clearance(p, V, starts: int = 3, seed: int = 0) -> float:
    """max over planes (n, b), |n| <= 1, of s with n.p - b >= s and n.V_k <= b (SciPy SLSQP).

    For p outside the convex hull of the vertices V (m, 3) this is the Euclidean distance from p
    to the hull (LP duality); the planner imposes the same inequalities per collocation point.
    """
    p, V = np.asarray(p, float), np.asarray(V, float)
    rng = np.random.default_rng(seed)
    cons = [
        {"type": "ineq", "fun": lambda z: z[:3] @ p - z[3] - z[4]},
        {"type": "ineq", "fun": lambda z: z[3] - V @ z[:3]},
        {"type": "ineq", "fun": lambda z: 1.0 - z[:3] @ z[:3]},
    ]
    best = -np.inf
    for k in range(starts):
        n0 = p - V.mean(axis=0) if k == 0 else rng.normal(size=3)
        n0 = n0 / np.linalg.norm(n0)
        b0 = float(np.max(V @ n0))
        z0 = np.array([*n0, b0, n0 @ p - b0])
        res = scipy.optimize.minimize(lambda z: -z[4], z0, constraints=cons, method="SLSQP",
                                      options={"ftol": 1e-12, "maxiter": 200})
        z = res.x
        # Score by the certificate the plane gives, not by the solver's claim.
        n = z[:3] / max(1.0, np.linalg.norm(z[:3]))
        best = max(best, float(n @ p - np.max(V @ n)))
    return best


def shared_pixels(K, width, height, o1, r1, o2, r2) -> int:
    """Pixels of a width x height image hit by both balls (each ray-cast on its bounding box)."""
    return _shared(window_mask(K, width, height, o1, r1), window_mask(K, width, height, o2, r2))


@dataclass
class ImageCheck:
    """What a camera at one pose sees of spheres and points (pixels of K)."""

    sphere_raster_margin: np.ndarray  # (ns, 4) left/right/top/bottom from hit pixel centres; -inf if no hit
    sphere_exact_margin: np.ndarray  # (ns, 4) from exact pixel extremes; -inf if not in front
    point_margin: np.ndarray  # (np, 4) exact; -inf if not in front
    shared_pixels: dict = field(default_factory=dict)  # (i, j) sphere pair -> number of shared pixels
    point_on_blob: dict = field(default_factory=dict)  # (i, j) sphere i, point j -> ray meets ball
    point_hidden: dict = field(default_factory=dict)  # (i, j) -> segment camera-point meets ball
    point_pixel_in_mask: dict = field(default_factory=dict)  # (i, j) -> the point's pixel is hit

    def worst_margin(self) -> float:
        """Smallest margin (px) over spheres (raster) and points."""
        vals = [self.sphere_raster_margin.ravel(), self.point_margin.ravel()]
        vals = np.concatenate(vals)
        return float(vals.min()) if vals.size else np.inf


class WindowMask(NamedTuple):
    """A silhouette ray-cast on the pixel window [u0, u0 + w) x [v0, v0 + h) of the image."""

    u0: int
    v0: int
    mask: np.ndarray  # (h, w) bool, [row, column]


def window_mask(K, width: int, height: int, center, radius, pad: int = 3) -> WindowMask:
    """Ray-cast a camera-frame ball on its exact pixel bounding box padded by `pad` px and
    clipped to the image (the whole image if the ball is not in front of the camera).

    The padding must stay empty where it lies inside the image: a hit there would mean the
    bounding-box oracle is wrong, and raises.
    """
    K = np.asarray(K, float)
    c, r = np.asarray(center, float), float(radius)
    if c[2] <= r:
        return WindowMask(0, 0, raycast_sphere_mask(K, width, height, c, r))
    e = sphere_pixel_extremes(K, c, r)[0]
    u0 = int(np.clip(np.floor(e[0]) - pad, 0, width))
    u1 = int(np.clip(np.ceil(e[1]) + pad, 0, width))
    v0 = int(np.clip(np.floor(e[2]) - pad, 0, height))
    v1 = int(np.clip(np.ceil(e[3]) + pad, 0, height))
    if u1 <= u0 or v1 <= v0:
        return WindowMask(0, 0, np.zeros((0, 0), bool))
    Kw = K.copy()
    Kw[0, 2] -= u0
    Kw[1, 2] -= v0  # the window's pixel (0, 0) is the image's (u0, v0)
    m = raycast_sphere_mask(Kw, u1 - u0, v1 - v0, c, r)
    edges = [(u0 > 0, m[:, 0]), (u1 < width, m[:, -1]), (v0 > 0, m[0, :]), (v1 < height, m[-1, :])]
    if any(inner and edge.any() for inner, edge in edges):
        raise AssertionError("silhouette reaches the padding of its exact bounding box")
    return WindowMask(u0, v0, m)


def _mask_margins(wm: WindowMask, width: int, height: int) -> np.ndarray:
    rows = np.flatnonzero(wm.mask.any(axis=1)) + wm.v0
    cols = np.flatnonzero(wm.mask.any(axis=0)) + wm.u0
    if rows.size == 0:
        return np.full(4, -np.inf)
    # Hit pixel centres are at (col + 0.5, row + 0.5).
    return np.array([cols[0] + 0.5, width - (cols[-1] + 0.5), rows[0] + 0.5, height - (rows[-1] + 0.5)])


def _shared(a: WindowMask, b: WindowMask) -> int:
    """Pixels hit in both window masks (image coordinates)."""
    u0, v0 = max(a.u0, b.u0), max(a.v0, b.v0)
    u1 = min(a.u0 + a.mask.shape[1], b.u0 + b.mask.shape[1])
    v1 = min(a.v0 + a.mask.shape[0], b.v0 + b.mask.shape[0])
    if u1 <= u0 or v1 <= v0:
        return 0
    ma = a.mask[v0 - a.v0:v1 - a.v0, u0 - a.u0:u1 - a.u0]
    mb = b.mask[v0 - b.v0:v1 - b.v0, u0 - b.u0:u1 - b.u0]
    return int(np.count_nonzero(ma & mb))


def _hit_at(wm: WindowMask, col: int, row: int) -> bool:
    i, j = row - wm.v0, col - wm.u0
    return bool(0 <= i < wm.mask.shape[0] and 0 <= j < wm.mask.shape[1] and wm.mask[i, j])


def check_image(K, width: int, height: int, sphere_centers, sphere_radii, points) -> ImageCheck:
    """Ray-cast every sphere's silhouette and project every point (camera-frame inputs)."""
    K = np.asarray(K, float)
    C = np.asarray(sphere_centers, float).reshape(-1, 3)
    r = np.asarray(sphere_radii, float).reshape(-1)
    P = np.asarray(points, float).reshape(-1, 3)
    masks = [window_mask(K, width, height, c, rr) for c, rr in zip(C, r)]
    raster = np.array([_mask_margins(m, width, height) for m in masks]).reshape(-1, 4)
    exact = np.full((len(C), 4), -np.inf)
    front = C[:, 2] > r
    if front.any():
        e = sphere_pixel_extremes(K, C[front], r[front])
        exact[front] = np.column_stack([e[:, 0], width - e[:, 1], e[:, 2], height - e[:, 3]])
    pm = np.full((len(P), 4), -np.inf)
    pf = P[:, 2] > 0
    if pf.any():
        uv = project_point_pixel(K, P[pf])
        pm[pf] = np.column_stack([uv[:, 0], width - uv[:, 0], uv[:, 1], height - uv[:, 1]])
    out = ImageCheck(raster, exact, pm)
    for i in range(len(C)):
        for j in range(i + 1, len(C)):
            out.shared_pixels[(i, j)] = _shared(masks[i], masks[j])
        for j, H in enumerate(P):
            out.point_on_blob[(i, j)] = ray_ball_distance(C[i], H) <= r[i]
            out.point_hidden[(i, j)] = segment_ball_distance(C[i], H) < r[i]
            hit = False
            if H[2] > 0:
                u, v = project_point_pixel(K, H)
                hit = _hit_at(masks[i], int(np.floor(u)), int(np.floor(v)))
            out.point_pixel_in_mask[(i, j)] = hit
    return out


def cayley_straight_line(R_end, t_end, w) -> tuple[np.ndarray, np.ndarray]:
    """Pose at w of the straight line q(w) = w q_f, t(w) = w t_f (via SciPy's rotations).

    q = tan(theta/2) u (docs/math.md §6), so R(w q_f) is the rotation about u by 2 atan(w tan(theta/2)).
    """
    rv = Rotation.from_matrix(np.asarray(R_end, float)).as_rotvec()
    theta = np.linalg.norm(rv)
    u = rv / theta if theta > 0 else np.zeros(3)
    angle = 2 * np.arctan(w * np.tan(theta / 2))
    return Rotation.from_rotvec(angle * u).as_matrix(), w * np.asarray(t_end, float)


def straight_line_is_clear(scenario, samples: int = 21) -> bool:
    """Whether the straight line from F° to F* keeps every margin at `samples` values of w
    (the tests of ``pose_is_clear`` with the scenario's margins and K_estimated)."""
    sc = scenario
    m = sc.planner.margins
    R_end = sc.initial.R.T @ sc.desired.R
    t_end = sc.initial.R.T @ (sc.desired.t - sc.initial.t)
    r = np.asarray(sc.target.radii, float)
    C = []
    for w in np.linspace(0.0, 1.0, samples):
        R, t = compose(sc.initial.R, sc.initial.t, *cayley_straight_line(R_end, t_end, w))
        C.append(in_frame(R, t, sc.target.centers))
    C = np.array(C)  # (samples, n, 3)
    if np.any(C[..., 2] <= r) or np.any((r > 0) & (np.linalg.norm(C, axis=2) - r < m.clearance)):
        return False
    e = sphere_pixel_extremes(sc.camera.K_estimated, C.reshape(-1, 3), np.tile(np.maximum(r, 1e-12), samples))
    if (e[:, [0, 2]].min() < m.image_px or e[:, 1].max() > sc.camera.width - m.image_px
            or e[:, 3].max() > sc.camera.height - m.image_px):
        return False
    return all(cone_gap_deg(Cw[i], r[i], Cw[j], r[j]) >= m.occlusion_deg
               for Cw in C for i in range(len(r)) for j in range(i + 1, len(r)))


def cone_gaps_deg(C, r) -> np.ndarray:
    """``cone_gap_deg`` of every entity pair, vectorised: camera-frame centres C (m, n, 3), radii
    r (n,) -> (m, n (n - 1) / 2) in the order (0, 1), (0, 2), ..., (1, 2), ..."""
    C, r = np.asarray(C, float), np.asarray(r, float)
    i, j = np.triu_indices(len(r), 1)
    a, b = C[:, i], C[:, j]
    na, nb = np.linalg.norm(a, axis=2), np.linalg.norm(b, axis=2)
    ang = np.arctan2(np.linalg.norm(np.cross(a, b), axis=2), np.einsum("mkd,mkd->mk", a, b))
    return np.degrees(ang - np.arcsin(np.minimum(r[i] / na, 1.0))
                      - np.arcsin(np.minimum(r[j] / nb, 1.0)))


def tangent_pixel_extremes(K, C, r) -> np.ndarray:
    """(..., 4) [u_min, u_max, v_min, v_max] of camera-frame balls C (..., 3), radii r, for a
    zero-skew K (points: r = 0), vectorised.

    u = fx X/Z + cx depends on X and Z only, so its extremes over the ball are those over the
    ball's projection on the XZ plane, a disk of the same centre and radius: the two tangent
    rays through the camera centre, at atan2(X, Z) +- asin(r / |(X, Z)|) (likewise v with Y).
    ``sphere_pixel_extremes`` (a limb-circle search) is the slower reference it is checked
    against."""
    K, C = np.asarray(K, float), np.asarray(C, float)
    assert K[0, 1] == 0 and K[1, 0] == 0 and K[2, 0] == 0 and K[2, 1] == 0 and K[2, 2] == 1
    out = []
    for axis, f, c in ((0, K[0, 0], K[0, 2]), (1, K[1, 1], K[1, 2])):
        a = np.arctan2(C[..., axis], C[..., 2])
        with np.errstate(invalid="ignore"):  # NaN where the camera is inside: a violation
            b = np.arcsin(r / np.hypot(C[..., axis], C[..., 2]))
        out += [c + f * np.tan(a - b), c + f * np.tan(a + b)]
    return np.stack(out, axis=-1)


def cayley_matrix(q) -> np.ndarray:
    """(m, 3, 3) rotations of Cayley (Gibbs) vectors q (m, 3): by 2 atan|q| about q (SciPy)."""
    q = np.atleast_2d(np.asarray(q, float))
    n = np.linalg.norm(q, axis=1, keepdims=True)
    rotvec = np.where(n > 0, 2 * np.arctan(n) * q / np.where(n > 0, n, 1), 0.0)
    return Rotation.from_rotvec(rotvec).as_matrix()


def polynomial_path(R_p, q_0, q_f, t_f, length, degree, x, w) -> tuple[np.ndarray, np.ndarray]:
    """(R (m, 3, 3), t (m, 3)) of the planner's path at w (m,) in F°, written out (docs/design.md
    §7): R = R_p Cay(q), q = (1 - w) q_0 + w q_f + w (1 - w) sum_k a_k w^k, t = w t_f +
    w (1 - w) L sum_k b_k w^k, with x = (a_0 .. a_{d_r - 2}, b_0 .. b_{d_t - 2}, ...) (3 each)
    and degree = (d_r, d_t); Cay by SciPy (``cayley_matrix``)."""
    n_rot, n_trans = degree[0] - 1, degree[1] - 1
    x = np.asarray(x, float)
    a = x[:3 * n_rot].reshape(n_rot, 3)
    b = x[3 * n_rot:3 * (n_rot + n_trans)].reshape(n_trans, 3)
    W = np.asarray(w, float)[:, None]

    def poly(c):
        return sum(ck * W**k for k, ck in enumerate(c)) if len(c) else 0 * W

    q = (1 - W) * np.asarray(q_0, float) + W * np.asarray(q_f, float) + W * (1 - W) * poly(a)
    t = W * np.asarray(t_f, float) + W * (1 - W) * length * poly(b)
    return np.asarray(R_p, float) @ cayley_matrix(q), t


def obstacle_signed_distance(obstacle):
    """The exact signed distance function points (..., 3) -> (...) of a box or ball obstacle
    (``visibility_oracle``'s formulas)."""
    if obstacle.kind == "box":
        def f(P):
            return box_signed_distance(P.reshape(-1, 3), obstacle.center, obstacle.size,
                                       obstacle.R).reshape(P.shape[:-1])
    else:
        def f(P):
            return ball_signed_distance(P.reshape(-1, 3), obstacle.center,
                                        obstacle.radius).reshape(P.shape[:-1])
    return f


def hull_distance(distance, apex, center, radius: float, coarse: int = 33,
                  iterations: int = 70) -> np.ndarray:
    """Distance (m,) between a convex obstacle (its signed distance function) and the convex
    hull of each camera centre apex (m, 3) and the ball (center, radius) (a segment for
    radius 0). The hull is the union over s in [0, 1] of B(apex + s (center - apex), s radius),
    so the distance is min_s phi(s), phi(s) = distance(apex + s (center - apex)) - s radius,
    a convex function: a grid of `coarse` s, then golden-section search in the two cells
    around the grid's minimum (to ~1e-14 in s)."""
    apex = np.atleast_2d(np.asarray(apex, float))
    d = np.asarray(center, float) - apex  # (m, 3)

    def phi(s):  # s (m, k) -> (m, k)
        return distance(apex[:, None, :] + s[..., None] * d[:, None, :]) - s * radius

    grid = np.linspace(0.0, 1.0, coarse)
    F = phi(np.broadcast_to(grid, (len(apex), coarse)))
    k = F.argmin(axis=1)
    a, b = grid[np.maximum(k - 1, 0)], grid[np.minimum(k + 1, coarse - 1)]
    g = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(iterations):
        x1, x2 = b - g * (b - a), a + g * (b - a)
        left = phi(x1[:, None])[:, 0] < phi(x2[:, None])[:, 0]  # the minimum is in [a, x2]
        a, b = np.where(left, a, x1), np.where(left, x2, b)
    return np.minimum(F.min(axis=1), phi((0.5 * (a + b))[:, None])[:, 0])


def dense_shortfall(scenario, R, t, samples_w, ramp_w: float, spheres: int) -> dict:
    """Worst (margin - requirement) per kind (depth, fov, occlusion, collision, and with
    obstacles and planner.visibility on, visibility; units of docs/design.md §5) of camera
    poses (R (m, 3, 3), t (m, 3)) in F° at samples_w (m,), against the scenario's margins
    with K_estimated: exact pixel extremes by tangent rays, cone angles, depths, the camera
    centre's distance to each target sphere (spheres: how many entities are spheres, they come
    first) and to each obstacle (exact signed distances), and each obstacle's distance to every
    entity's viewing cone (``hull_distance``). Near an end whose own margin is below the
    requirement, the requirement ramps linearly from that margin to the full one over ramp_w
    of w (planner.end_margins: ramp)."""
    sc, w = scenario, np.asarray(samples_w, float)
    m, K = sc.planner.margins, sc.camera.K_estimated
    R_w = np.einsum("ij,mjk->mik", sc.initial.R, R)  # F° -> world (``compose``, vectorised)
    t_w = t @ sc.initial.R.T + sc.initial.t
    C_w, r = np.asarray(sc.target.centers, float), np.asarray(sc.target.radii, float)
    C = np.einsum("mji,mnj->mni", R_w, C_w[None] - t_w[:, None, :])  # R^T (P - t) per pose
    h0 = np.clip(1 - w / ramp_w, 0, None)[:, None]
    h1 = np.clip(1 - (1 - w) / ramp_w, 0, None)[:, None]

    def worst(values, need):
        req = need + (np.minimum(need, values[0]) - need) * h0 \
            + (np.minimum(need, values[-1]) - need) * h1
        return float(np.min(values - req))

    e = tangent_pixel_extremes(K, C, r)
    px = np.concatenate([e[..., 0], sc.camera.width - e[..., 1], e[..., 2],
                         sc.camera.height - e[..., 3]], axis=1)
    dist = [obstacle_signed_distance(ob) for ob in sc.obstacles]
    collision = np.column_stack([np.linalg.norm(C[:, :spheres], axis=2) - r[:spheres],
                                 *(f(t_w) for f in dist)])
    out = {"depth": worst(C[:, :, 2] - r, m.depth), "fov": worst(px, m.image_px),
           "occlusion": worst(cone_gaps_deg(C, r), m.occlusion_deg),
           "collision": worst(collision, m.clearance)}
    if dist and sc.planner.visibility:
        sight = np.column_stack([hull_distance(f, t_w, c, ri) for f in dist for c, ri in zip(C_w, r)])
        out["visibility"] = worst(sight, m.visibility)
    return out


def plan_shortfall(scenario, plan, ramp_w: float, samples: int = 10_001, x=None) -> dict:
    """``dense_shortfall`` of a planned path (``polynomial_path`` with the plan's pivot, length,
    degrees and coefficients, or coefficients x on that pivot: zeros give its straight line)
    at `samples` evenly spaced w, for the scenario as the planner believed it (its initial and
    desired poses, K_estimated). Asserts that the path's ends are the scenario's poses (so the
    plan's pivot cannot bend them), that the formula is the plan's own pose (x None) on 11 w,
    and that the tangent-ray extremes match ``sphere_pixel_extremes`` on every 100th w."""
    sc = scenario
    w = np.linspace(0.0, 1.0, samples)
    pv = plan.pivot
    R_end = sc.initial.R.T @ sc.desired.R
    t_end = sc.initial.R.T @ (sc.desired.t - sc.initial.t)
    R, t = polynomial_path(pv.R, pv.q_0, pv.q_f, t_end, plan.length, plan.degree,
                           plan.x if x is None else x, w)
    assert np.allclose(R[0], np.eye(3), atol=1e-9) and np.allclose(t[0], 0, atol=1e-9)
    assert np.allclose(R[-1], R_end, atol=1e-9) and np.allclose(t[-1], t_end, atol=1e-9)
    if x is None:
        for k in range(0, samples, max(samples // 10, 1)):
            p = plan.pose(w[k])
            assert np.allclose(R[k], p.R, atol=1e-9) and np.allclose(t[k], p.t, atol=1e-9), w[k]
    sub = range(0, samples, 100)
    C = np.array([in_frame(*compose(sc.initial.R, sc.initial.t, R[k], t[k]), sc.target.centers)
                  for k in sub]).reshape(-1, 3)
    r = np.tile(np.asarray(sc.target.radii, float), len(sub))
    front = C[:, 2] > r  # else the depth row fails anyway, and the extremes mean nothing
    ref = sphere_pixel_extremes(sc.camera.K_estimated, C[front], np.maximum(r[front], 1e-12))
    got = tangent_pixel_extremes(sc.camera.K_estimated, C[front], r[front])
    assert np.allclose(got, ref, atol=1e-6, rtol=1e-9)
    return dense_shortfall(sc, R, t, w, ramp_w, len(sc.target.spheres))


def rotation_from_rotvec(rv) -> np.ndarray:
    """R = exp([rv]x) by SciPy (independent of vsplan.geometry)."""
    return Rotation.from_rotvec(np.asarray(rv, float)).as_matrix()


# ==============================================================================================
# Scenes (vsplan dataclasses; docs/design.md §6)
# ==============================================================================================

def paper_three_spheres(**planner):
    """Sec. 4.2 of the paper with docs/design.md §6's choices: three spheres r = 2, world = F*."""
    from vsplan.geometry import Pose
    from vsplan.scenario import CameraSpec, Noise, PlannerConfig, Scenario
    from vsplan.target import Sphere, Target

    cam = CameraSpec(K=np.array([[400, 0, 400], [0, 400, 300], [0, 0, 1.0]]),
                     K_estimated=np.array([[410, 0, 405], [0, 380, 305], [0, 0, 1.0]]),
                     width=800, height=600, noise=Noise(0.5, 1.0))
    tgt = Target([Sphere([-10, 2, 20], 2), Sphere([-6, 3, 25], 2), Sphere([5, 5, 20], 2)])
    return Scenario(name="paper-three-spheres", camera=cam,
                    initial=Pose.from_rotvec([0, np.pi / 3, -np.pi / 6], [-20, 7, 18]),
                    desired=Pose.identity(), target=tgt, planner=PlannerConfig(**planner))


def paper_sphere_points_obstacle(**planner):
    """Sec. 4.1 with docs/design.md §6's choices: sphere r = 3, two points, a box obstacle."""
    from vsplan.geometry import Pose
    from vsplan.scenario import BoxObstacle, CameraSpec, Noise, PlannerConfig, Scenario
    from vsplan.target import Point, Sphere, Target

    cam = CameraSpec(K=np.array([[500, 0, 400], [0, 500, 300], [0, 0, 1.0]]),
                     K_estimated=np.array([[508, 0, 403], [0, 496, 302], [0, 0, 1.0]]),
                     width=800, height=600, noise=Noise(0.5, 1.0))
    tgt = Target([Sphere([0, 0, 20], 3)], [Point([6, 4, 20]), Point([-5, -6, 22])])
    return Scenario(name="paper-sphere-points-obstacle", camera=cam,
                    initial=Pose.from_rotvec([np.pi / 12, np.pi / 4, -np.pi / 6], [-35, 10, 10]),
                    desired=Pose.identity(), target=tgt,
                    obstacles=(BoxObstacle(np.array([-16, 4, 2.0]), np.array([10, 12, 14.0]), np.eye(3)),),
                    planner=PlannerConfig(**planner))


PAPER_SCENES = {
    "paper_three_spheres": paper_three_spheres,
    "paper_sphere_points_obstacle": paper_sphere_points_obstacle,
}


def yaml_scene(name: str):
    """The shipped YAML scene `scenarios/<name>.yaml` (it must exist)."""
    from vsplan.scenario import load_scenario
    return load_scenario(ROOT / "scenarios" / f"{name}.yaml")


def paper_scene(name: str):
    """(scenario, source): the shipped YAML scene, loaded by vsplan's own loader."""
    return yaml_scene(name), "yaml"


def random_scene(rng: np.random.Generator, **planner):
    """A random scene: 3-5 spheres around (0, 0, 20), F* = identity, F° looking at the target.

    Spheres (r 1.5-2.5) are spread over +-8 x +-5 x +-6 around (0, 0, 20), 1 unit apart at
    least; the initial camera sits 18-28 units from their mean, off the optical axis
    of F* (45-95 deg: behind or beside the target, like the paper), looking at the target with a random roll of +-40 deg; K_estimated is
    off the true K by up to 8 px. The caller filters the ends (``pose_is_clear``).
    """
    from vsplan.geometry import Pose
    from vsplan.scenario import CameraSpec, PlannerConfig, Scenario
    from vsplan.target import Sphere, Target

    n = int(rng.integers(3, 6))
    centres, radii = [], []
    while len(centres) < n:
        c = np.array([0.0, 0.0, 20.0]) + rng.uniform([-8, -5, -6], [8, 5, 6])
        r = float(rng.uniform(1.5, 2.5))
        if all(np.linalg.norm(c - c2) > r + r2 + 1.0 for c2, r2 in zip(centres, radii)):
            centres.append(c)
            radii.append(r)
    f = rng.uniform(400, 500)
    K = np.array([[f, 0, 400], [0, f * rng.uniform(0.95, 1.05), 300], [0, 0, 1.0]])
    K_est = K + np.array([[rng.uniform(-8, 8), 0, rng.uniform(-5, 5)],
                          [0, rng.uniform(-8, 8), rng.uniform(-5, 5)], [0, 0, 0]])
    target_c = np.mean(centres, axis=0)
    tilt = np.radians(rng.uniform(45, 95))
    azim = rng.uniform(0, 2 * np.pi)
    back = np.array([np.sin(tilt) * np.cos(azim), np.sin(tilt) * np.sin(azim), -np.cos(tilt)])
    t0 = target_c + rng.uniform(18, 28) * back
    z = (target_c - t0) / np.linalg.norm(target_c - t0)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R0 = np.column_stack([x, y, z]) @ rotation_from_rotvec([0, 0, np.radians(rng.uniform(-40, 40))])
    cam = CameraSpec(K=K, K_estimated=K_est, width=800, height=600)
    return Scenario(name="random", camera=cam, initial=Pose(R0, t0), desired=Pose.identity(),
                    target=Target([Sphere(c, r) for c, r in zip(centres, radii)]),
                    planner=PlannerConfig(**planner))
