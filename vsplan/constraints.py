"""Constraint margins: depth, field of view, occlusion, collision, visibility.

The maths: docs/math.md §2-§4 (image margins) and §9-§10 (clearance, obstacles in view).
Each margin is a CasADi expression of camera-frame centres c and radii r (a point is a sphere
of radius 0), so it serves inside the NLP and, through ``casadi.Function``, for numbers.
Two forms exist for some kinds, with the same sign:

* smooth forms for the optimizer (``*_nlp``): length or dimensionless, well scaled;
* report forms in the units of docs/design.md §5: depth (length), fov (px), occlusion (deg),
  collision and visibility (length).

A margin >= 0 means satisfied; the required safety margins are handled by the caller
(shifted border lines for fov, an angle gamma for occlusion, a clearance for collision).
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from .features import sphere_ellipse_expr


# --- depth --------------------------------------------------------------------------------------

def depth_margin(c, r):
    """z0 - r: distance (length) of the entity's nearest point in front of the image plane z=0."""
    return c[2] - r


# --- field of view -----------------------------------------------------------------------------

def fov_margins_nlp(c, r, normals):
    """n_i . c - r for the 4 unit frustum normals (4, 3) (docs/math.md §2 plane form), length.

    >= 0 for all i  <=>  the whole sphere (or the point, r = 0) is inside the image shrunk by
    the margin baked into the normals (vsplan.camera.frustum_planes); this implies z0 > r.
    """
    return ca.mtimes(normals, c) - r


def image_margins_px_expr(K, width, height, c, r):
    """Pixel distance of an entity's image from the left, right, top, bottom borders (4,).

    The pixel ellipse has centre K (xc, yc, 1) and matrix M_pix = K2 M K2^T with M = 4 n
    (docs/math.md §1); its support in a unit direction d is d.centre + sqrt(d^T M_pix d), exact
    also with skew. -inf when the entity is not in front of the camera (z0 <= r).
    """
    e = sphere_ellipse_expr(c, r)
    K = ca.reshape(K, 3, 3) if K.shape != (3, 3) else K
    centre = ca.mtimes(K, ca.vertcat(e[0], e[1], 1))[:2]
    M = 4 * ca.vertcat(ca.horzcat(e[2], e[3]), ca.horzcat(e[3], e[4]))
    K2 = K[:2, :2]
    Mp = ca.mtimes(ca.mtimes(K2, M), K2.T)
    hu, hv = ca.sqrt(ca.fmax(Mp[0, 0], 0)), ca.sqrt(ca.fmax(Mp[1, 1], 0))
    m = ca.vertcat(centre[0] - hu, width - centre[0] - hu, centre[1] - hv, height - centre[1] - hv)
    return ca.if_else(c[2] > r, m, -ca.inf * ca.DM.ones(4))


# --- occlusion (viewing cones, docs/math.md §3-§4) ----------------------------------------------------

def cone_margin_nlp(c1, r1, c2, r2, gamma):
    """cos(b1 + b2 + gamma) - cos(angle(c1, c2)), dimensionless; >= 0 <=> cones apart by gamma.

    b_i = asin(r_i/|c_i|), k_i = sqrt(|c_i|^2 - r_i^2) (docs/math.md §4: g12 = k1k2 - c1.c2 - r1r2
    is the gamma = 0 case times |c1||c2|); smooth wherever |c_i| > r_i. r = 0 gives the
    point test g_p of docs/math.md §3.
    """
    n1, n2 = ca.norm_2(c1), ca.norm_2(c2)
    # Guard: an iterate may put the camera inside a ball (|c| < r), where the cone is
    # undefined; k ~ 0 there keeps the margin finite and negative instead of NaN.
    # The floor is positive so that the derivative of sqrt stays finite (0 * inf = NaN).
    k1 = ca.sqrt(ca.fmax(n1**2 - r1**2, 0) + 1e-12 * n1**2)
    k2 = ca.sqrt(ca.fmax(n2**2 - r2**2, 0) + 1e-12 * n2**2)
    cos_sum = (k1 * k2 - r1 * r2) * ca.cos(gamma) - (r1 * k2 + r2 * k1) * ca.sin(gamma)
    return (cos_sum - ca.dot(c1, c2)) / (n1 * n2)


def cone_separation_deg(c1, r1, c2, r2):
    """angle(c1, c2) - b1 - b2 in degrees: angular gap between the two viewing cones."""
    angle = ca.atan2(ca.norm_2(ca.cross(c1, c2)), ca.dot(c1, c2))
    b1 = ca.asin(ca.fmin(r1 / ca.norm_2(c1), 1))
    b2 = ca.asin(ca.fmin(r2 / ca.norm_2(c2), 1))
    return (angle - b1 - b2) * 180 / ca.pi


def paper_point_occlusion(o, H):
    """Eq (19) in the camera frame, |o|^2 - o.H (length^2): neither necessary nor sufficient
    for visibility (docs/math.md §3); kept only as the paper's option."""
    return ca.dot(o, o) - ca.dot(o, H)


# --- collision and obstacles --------------------------------------------------------------------

def ball_distance(p, center, radius):
    """Signed distance (length) from point p to a ball's surface."""
    return ca.norm_2(p - center) - radius


def box_distance(p, center, half, R):
    """Exact signed distance (length) from p to a box (centre, half sizes, axes R in columns)."""
    return box_distance_local(ca.mtimes(R.T, p - center), half)


def box_distance_local(q, half):
    """box_distance of the point q given in the box's own frame (centre 0, axes x, y, z)."""
    q = ca.fabs(q) - half
    return ca.norm_2(ca.fmax(q, 0)) + ca.fmin(ca.mmax(q), 0)


def box_vertices(center, size, R) -> np.ndarray:
    """(8, 3) corners of a box with full side lengths size and axes R, same frame as centre."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return np.asarray(center, float) + (signs * (0.5 * np.asarray(size, float))) @ np.asarray(R).T


# --- numeric wrappers ---------------------------------------------------------------------------

@lru_cache(maxsize=None)
def _image_margins_fn() -> ca.Function:
    K, W, H = ca.SX.sym("K", 3, 3), ca.SX.sym("W"), ca.SX.sym("H")
    c, r = ca.SX.sym("c", 3), ca.SX.sym("r")
    return ca.Function("image_margins_px", [K, W, H, c, r], [image_margins_px_expr(K, W, H, c, r)])


def image_margins_px(K, width, height, centers_cam, radii) -> np.ndarray:
    """(n, 4) pixel distance of each entity's image from the left, right, top, bottom border.

    centers_cam (n, 3) camera frame, radii (n,) (0 for points); negative = outside the image,
    -inf = not in front of the camera.
    """
    C = np.atleast_2d(np.asarray(centers_cam, float))
    r = np.broadcast_to(np.asarray(radii, float), (len(C),))
    fn = _image_margins_fn().map(len(C))
    return np.array(fn(np.asarray(K, float), float(width), float(height), C.T, r)).T


def obstacle_distance(point, obstacle) -> float:
    """Signed distance (length) from a point to the surface of a box or sphere obstacle."""
    p = np.asarray(point, float).reshape(3)
    if obstacle.kind == "box":
        d = box_distance(p, np.asarray(obstacle.center, float), 0.5 * np.asarray(obstacle.size, float),
                         ca.DM(np.asarray(obstacle.R, float)))
    else:
        d = ball_distance(p, np.asarray(obstacle.center, float), float(obstacle.radius))
    return float(d)


# --- obstacles hiding the target (issue #10) ----------------------------------------------------

def sight_clearance(apex, center, radius, distance, iterations: int = 40):
    """Signed distance (length) between a convex obstacle and the viewing cone of a ball.

    The cone is the convex hull of the camera centre `apex` and the ball (center, radius), i.e.
    the union over s in [0, 1] of the balls B(apex + s (center - apex), s radius); so the
    distance is min_s phi(s) with phi(s) = distance(apex + s (center - apex)) - s radius.
    `distance` is the obstacle's signed distance function, which is convex for a convex set,
    so phi is convex and golden-section search finds its minimum (to 0.618^iterations in s;
    the ends s = 0, 1 are evaluated exactly). radius = 0 gives the line of sight to a point.
    """
    return _convex_minimum(lambda s: distance(apex + s * (center - apex)) - s * radius, iterations)


def box_sight_clearance(apex, center, radius, box_center, half, R, iterations: int = 40):
    """sight_clearance to a box (centre, half sizes, axes R in columns), with the segment
    apex + s (center - apex) moved into the box frame once (q(s) = q(0) + s dq, affine): the
    same phi(s) as through box_distance, in about half its instructions a golden step."""
    q0, dq = ca.mtimes(R.T, apex - box_center), ca.mtimes(R.T, center - apex)
    return _convex_minimum(lambda s: box_distance_local(q0 + s * dq, half) - s * radius,
                           iterations)


GOLDEN = (5**0.5 - 1) / 2  # the golden section's ratio


def _golden_step(phi, a, b, f1, f2):
    """One golden-section step on the bracket [a, b] with f1, f2 = phi at its golden points
    x1 < x2: the new (a, b, f1, f2)."""
    g = GOLDEN
    left = f1 < f2  # the minimum lies in [a, x2]: x2 becomes b, x1 becomes x2
    x1, x2 = b - g * (b - a), a + g * (b - a)
    a, b = ca.if_else(left, a, x1), ca.if_else(left, x2, b)
    fn = phi(ca.if_else(left, b - g * (b - a), a + g * (b - a)))  # the new golden point
    return a, b, ca.if_else(left, fn, f2), ca.if_else(left, f1, fn)


def _symbolic_step(phi, f1):
    """_golden_step as one SX function of (a, b, f1, f2, phi's other symbols), for a phi of SX.

    A call inlines the same expression, so 40 steps cost 40 calls instead of 40 times the
    step's ~30 SX operations by Python (~15 ms of graph building per clearance function)."""
    if not isinstance(f1, ca.SX):
        return None  # numbers (or MX): the plain step
    bracket = [ca.SX.sym(f"golden_{k}") for k in ("a", "b", "f1", "f2")]
    out = _golden_step(phi, *bracket)
    own = {v.name() for v in bracket}
    rest = ca.vertcat(*(v for v in ca.symvar(ca.vertcat(*out)) if v.name() not in own))
    fn = ca.Function("golden_step", [*bracket, rest], list(out))
    return lambda a, b, f1, f2: fn(a, b, f1, f2, rest)


def _convex_minimum(phi, iterations: int):
    """min of a convex phi on [0, 1] by golden-section search (its ends evaluated exactly)."""
    g = GOLDEN
    a, b = 0.0, 1.0
    f1, f2 = phi(b - g * (b - a)), phi(a + g * (b - a))  # at x1 < x2, golden points of [a, b]
    step = _symbolic_step(phi, f1) or (lambda a, b, f1, f2: _golden_step(phi, a, b, f1, f2))
    for _ in range(iterations):
        a, b, f1, f2 = step(a, b, f1, f2)
    return ca.fmin(ca.fmin(f1, f2), ca.fmin(phi(0.0), phi(1.0)))


# --- joints (a robot arm carrying the camera, docs/design.md §17) ------------------------------

def joint_limit_margins(q, lower, upper):
    """(q - lower, upper - q) per joint (rad); limits already less the joint margin."""
    return q - lower, upper - q


def joint_speed_margin(dq_dw, dw_dt, vmax):
    """vmax - |dq/dw dw/dt| per joint (rad/s); its smooth NLP form is the two one-sided rows
    vmax -+ dq/dt."""
    return vmax - ca.fabs(dq_dw * dw_dt)


def manipulability_squared(J):
    """det(J J^T) of a (6, n) Jacobian as the product of the Cholesky pivots of J J^T
    (Yoshikawa's manipulability squared, m-based): the same number as a determinant, with a
    third of its AD Hessian cost in the NLP (0.39 ms against 1.1 ms per point on the UR5)."""
    A = ca.mtimes(J, J.T)
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    det = 1
    for j in range(n):
        pivot = A[j, j] - sum((L[j][k] ** 2 for k in range(j)), 0)
        det = det * pivot
        L[j][j] = ca.sqrt(ca.fmax(pivot, 1e-300))  # a singular J: pivot 0, no division by 0
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), 0)) / L[j][j]
    return det
