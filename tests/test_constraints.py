"""vsplan.constraints against independent oracles (docs/math.md "How verified"):

* field of view: exact pixel extremes of the limb circle (oracles.sphere_pixel_extremes) and
  plain perspective division for points;
* occlusion: ray-cast silhouettes (shared pixels) for sphere pairs, the segment/ball distance
  for point/sphere (docs/math.md §3's exact rule), and docs/math.md's counterexamples to eqs (19), (23);
* obstacles: brute-force sampling of rotated box surfaces, and the separating-plane clearance
  solved by SciPy (tests/plan_oracle.py).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from oracles import project_point_pixel, silhouette_moments, sphere_pixel_extremes
from plan_oracle import (
    BoxSampler,
    box_corners,
    box_contains,
    ray_ball_distance,
    sampled_box_distance,
    segment_ball_distance,
    separating_plane_clearance,
    shared_pixels,
)
from visibility_oracle import segments_hit_box
from vsplan import constraints as cons
from vsplan.camera import frustum_planes
from vsplan.scenario import BoxObstacle, SphereObstacle

K_PAPER = np.array([[508.0, 0.0, 403.0], [0.0, 496.0, 302.0], [0.0, 0.0, 1.0]])
K_SKEW = np.array([[508.0, 6.0, 403.0], [0.0, 496.0, 302.0], [0.0, 0.0, 1.0]])
W, H = 800, 600


# --- vectorised numeric wrappers of the expressions under test ----------------------------------

def _fn(name, expr, *shapes):
    syms = [ca.SX.sym(f"a{k}", *s) for k, s in enumerate(shapes)]
    return ca.Function(name, syms, [expr(*syms)])


FOV = _fn("fov", cons.fov_margins_nlp, (3, 1), (1, 1), (4, 3))
CONE = _fn("cone", cons.cone_margin_nlp, (3, 1), (1, 1), (3, 1), (1, 1), (1, 1))
SEP = _fn("sep", cons.cone_separation_deg, (3, 1), (1, 1), (3, 1), (1, 1))
EQ19 = _fn("eq19", cons.paper_point_occlusion, (3, 1), (3, 1))
BOX = _fn("box", cons.box_distance, (3, 1), (3, 1), (3, 1), (3, 3))


def many(fn, *args):
    """Evaluate fn on n cases: an (n, ...) array holds one value per case, anything else is shared."""
    n = max(len(a) for a in args if np.ndim(a) > 0 and np.shape(a)[0] != 4)
    ins = []
    for k, a in enumerate(args):
        a = np.asarray(a, float)
        rows, cols = fn.size_in(k)
        if a.ndim >= 1 and a.shape[0] == n and a.size == n * rows * cols:
            a = np.hstack([x.reshape(rows, cols, order="F") for x in a.reshape(n, -1)])
        ins.append(a)
    return np.array(fn.map(n)(*ins)).T.squeeze()


def spheres_near_image(rng, n, K, margin_px=0.0):
    """n camera-frame spheres whose images lie around the (shrunk) image, many near a border."""
    r = rng.uniform(0.5, 3.0, n)
    z = rng.uniform(3.0, 15.0, n) * r
    uv = np.column_stack([rng.uniform(-60, W + 60, n), rng.uniform(-60, H + 60, n)])
    xy = np.linalg.solve(K[:2, :2], (uv - K[:2, 2]).T).T
    return np.column_stack([xy * z[:, None], z]), r


# --- field of view ------------------------------------------------------------------------------

@pytest.mark.parametrize("K", [K_PAPER, K_SKEW], ids=["paper_K", "skew_K"])
def test_fov_plane_margins_agree_with_exact_pixel_extremes(K, record_error):
    """n_i.o - r >= 0 for all i <=> every pixel extreme is inside the image shrunk by 5 px."""
    rng = np.random.default_rng(11)
    m = 5.0
    C, r = spheres_near_image(rng, 1500, K)
    ext = sphere_pixel_extremes(K, C, r)
    exact = np.column_stack([ext[:, 0] - m, W - m - ext[:, 1], ext[:, 2] - m, H - m - ext[:, 3]])
    plane = many(FOV, C, r, frustum_planes(K, W, H, m))
    clear = np.abs(exact).min(axis=1) > 1e-6  # skip exact tangencies
    inside_exact = (exact >= 0).all(axis=1)
    inside_plane = (plane >= 0).all(axis=1)
    assert clear.sum() > 1400 and 200 < inside_exact.sum() < 1300  # both outcomes well represented
    assert np.array_equal(inside_exact[clear], inside_plane[clear])
    # Side by side: each plane margin has the sign of its own pixel margin.
    assert np.array_equal((exact >= 0)[clear], (plane >= 0)[clear])


@pytest.mark.parametrize("side", range(4))
def test_sphere_tangent_to_a_frustum_plane_touches_the_shrunk_border(side, record_error):
    """Moving a sphere until n_i.o = r puts its pixel extreme exactly on the shrunk border."""
    rng = np.random.default_rng(20 + side)
    m = 7.0
    N = frustum_planes(K_SKEW, W, H, m)
    worst = 0.0
    for _ in range(40):
        r = rng.uniform(0.5, 3.0)
        o = np.array([*rng.uniform(-0.3, 0.3, 2), 1.0]) * rng.uniform(4, 12) * r
        o = o - (N[side] @ o - r) * N[side]
        assert abs(float(FOV(o, r, N)[side])) < 1e-12
        e = sphere_pixel_extremes(K_SKEW, o, r)[0]
        border = [m, W - m, m, H - m][side]
        worst = max(worst, abs(e[side] - border))
    record_error("fov plane tangency vs pixel extreme (px)", worst)
    assert worst < 1e-6


def test_fov_plane_margins_of_points():
    """r = 0: n_i.P >= 0 <=> the projected pixel is inside the shrunk image."""
    rng = np.random.default_rng(3)
    m = 5.0
    N = frustum_planes(K_PAPER, W, H, m)
    C, _ = spheres_near_image(rng, 2000, K_PAPER)
    uv = project_point_pixel(K_PAPER, C)
    exact = np.column_stack([uv[:, 0] - m, W - m - uv[:, 0], uv[:, 1] - m, H - m - uv[:, 1]])
    plane = many(FOV, C, 0.0, N)
    assert np.array_equal(exact >= 0, plane >= 0)


@pytest.mark.parametrize("K", [K_PAPER, K_SKEW], ids=["paper_K", "skew_K"])
def test_image_margins_px_equal_exact_pixel_extremes(K, record_error):
    """image_margins_px: left/right/top/bottom distances in px, exact (also with skew)."""
    rng = np.random.default_rng(5)
    C, r = spheres_near_image(rng, 300, K)
    ext = sphere_pixel_extremes(K, C, r)
    exact = np.column_stack([ext[:, 0], W - ext[:, 1], ext[:, 2], H - ext[:, 3]])
    got = cons.image_margins_px(K, W, H, C, r)
    err = float(np.max(np.abs(got - exact)))
    record_error("image_margins_px vs exact extremes (px)", err)
    assert err < 1e-6
    uv = project_point_pixel(K, C)
    got_p = cons.image_margins_px(K, W, H, C, np.zeros(len(C)))
    exact_p = np.column_stack([uv[:, 0], W - uv[:, 0], uv[:, 1], H - uv[:, 1]])
    assert np.max(np.abs(got_p - exact_p)) < 1e-9


def test_image_margins_px_behind_camera_is_minus_inf():
    got = cons.image_margins_px(K_PAPER, W, H, [[0, 0, 1.0], [0, 0, -5.0], [1, 1, 20.0]], [2.0, 0.0, 1.0])
    assert np.all(got[0] == -np.inf) and np.all(got[1] == -np.inf) and np.all(np.isfinite(got[2]))


# --- sphere/sphere occlusion ---------------------------------------------------------------------

K_WIDE = np.array([[300.0, 0.0, 300.0], [0.0, 300.0, 300.0], [0.0, 0.0, 1.0]])


def test_window_ray_cast_equals_full_image_ray_cast():
    """Oracle self-check: casting on the padded exact bounding box loses no hit pixel."""
    from oracles import raycast_sphere_mask
    from plan_oracle import window_mask

    rng = np.random.default_rng(6)
    C, r = spheres_near_image(rng, 12, K_SKEW)
    for c, rr in zip(C, r):
        full = raycast_sphere_mask(K_SKEW, W, H, c, rr)
        wm = window_mask(K_SKEW, W, H, c, rr)
        placed = np.zeros_like(full)
        placed[wm.v0:wm.v0 + wm.mask.shape[0], wm.u0:wm.u0 + wm.mask.shape[1]] = wm.mask
        assert np.array_equal(full, placed)


def random_sphere_pairs(rng, n):
    """Pairs of disjoint balls in front of the camera, seen within the wide image, often close."""
    out = []
    while len(out) < n:
        r1, r2 = rng.uniform(0.5, 2.0, 2)
        o1 = np.array([*rng.uniform(-0.6, 0.6, 2), 1.0]) * rng.uniform(4, 10) * r1
        d = rng.normal(size=3)
        o2 = o1 + (r1 + r2 + rng.uniform(0.05, 3.0)) * d / np.linalg.norm(d)
        if o2[2] <= 1.5 * r2:
            continue
        e = sphere_pixel_extremes(K_WIDE, np.array([o1, o2]), np.array([r1, r2]))
        if e[:, [0, 2]].min() < 0 or e[:, 1].max() > 600 or e[:, 3].max() > 600:
            continue
        out.append((o1, r1, o2, r2))
    return out


def test_cone_separation_agrees_with_ray_cast_shared_pixels(record_error):
    """cone_separation_deg > 0 <=> no pixel is hit by both spheres (docs/math.md §4), 0 disagreements.

    Cases within 1 deg of tangency (a few pixels at f = 300) are skipped.
    """
    rng = np.random.default_rng(7)
    pairs = random_sphere_pairs(rng, 160)
    n_apart = n_overlap = 0
    for o1, r1, o2, r2 in pairs:
        sep = float(SEP(o1, r1, o2, r2))
        if abs(sep) < 1.0:
            continue
        shared = shared_pixels(K_WIDE, 600, 600, o1, r1, o2, r2)
        assert (sep > 0) == (shared == 0), (o1, r1, o2, r2, sep, shared)
        n_apart += sep > 0
        n_overlap += sep < 0
    assert n_apart > 30 and n_overlap > 30


def test_cone_separation_is_the_angular_gap_of_tangent_rays():
    """The gap equals the smallest angle between rays touching each ball (independent geometry).

    Rays tangent to ball i make the angle asin(r_i/|o_i|) with o_i; for disjoint cones the
    closest pair of tangent rays lies in the plane of o1 and o2, found here by sampling.
    """
    rng = np.random.default_rng(8)
    ang = np.linspace(-np.pi, np.pi, 40001)  # 0.009 deg steps
    checked = 0
    for o1, r1, o2, r2 in random_sphere_pairs(rng, 30):
        sep = float(SEP(o1, r1, o2, r2))
        if sep < 0.1:
            continue
        e1 = o1 / np.linalg.norm(o1)
        e2 = o2 - (o2 @ e1) * e1
        e2 /= np.linalg.norm(e2)
        rays = np.outer(np.cos(ang), e1) + np.outer(np.sin(ang), e2)  # unit rays in the plane

        def hits(o, r):
            s = np.maximum(rays @ o, 0.0)
            return np.linalg.norm(o - s[:, None] * rays, axis=1) <= r

        a1, a2 = ang[hits(o1, r1)], ang[hits(o2, r2)]
        gap = np.degrees(a2.min() - a1.max())  # e2 points from o1 towards o2: arc 2 lies after arc 1
        assert abs(gap - sep) < 0.025  # two sampling steps
        checked += 1
    assert checked > 10


def test_cone_margin_nlp_sign_and_zero_match_the_separation():
    """cone_margin_nlp(gamma) >= 0 <=> separation >= gamma, and it vanishes at gamma = separation."""
    rng = np.random.default_rng(9)
    for o1, r1, o2, r2 in random_sphere_pairs(rng, 200):
        sep = float(SEP(o1, r1, o2, r2))
        assert np.sign(float(CONE(o1, r1, o2, r2, 0.0))) == np.sign(sep)
        gamma = rng.uniform(0, 3)
        if abs(sep - gamma) > 1e-6:
            assert (float(CONE(o1, r1, o2, r2, np.radians(gamma))) >= 0) == (sep >= gamma)
        if sep > 0:
            assert abs(float(CONE(o1, r1, o2, r2, np.radians(sep)))) < 1e-12


def test_paper_eq23_counterexample_is_caught_by_the_cones():
    """docs/math.md §4: eq (23) says 'no occlusion' (+0.031) while the cones overlap by 2.69 deg."""
    o1, r1 = np.array([2.1, -1.0, 2.0]), 0.85
    o2, r2 = np.array([1.0, 1.0, 2.1]), 1.4
    sep = float(SEP(o1, r1, o2, r2))
    assert sep == pytest.approx(-2.69, abs=0.01)
    assert float(CONE(o1, r1, o2, r2, 0.0)) < 0
    # Eq (23) corrected, |c1 - c2| - l1 - l2, from quadrature moments (no vsplan formula).
    m1, m2 = silhouette_moments(o1, r1), silhouette_moments(o2, r2)
    c1, c2 = np.array([m1.xc, m1.yc]), np.array([m2.xc, m2.yc])
    u = (c2 - c1) / np.linalg.norm(c2 - c1)
    l1, l2 = (1 / np.sqrt(u @ np.linalg.solve(m.M, u)) for m in (m1, m2))
    assert np.linalg.norm(c1 - c2) - l1 - l2 == pytest.approx(0.031, abs=0.002)
    # Rendered: a normalized window [-0.5, 3] x [-2.5, 2.5] at 200 px per unit.
    K = np.array([[200.0, 0, 100.0], [0, 200.0, 500.0], [0, 0, 1]])
    assert shared_pixels(K, 700, 1000, o1, r1, o2, r2) > 500  # 770 at this resolution


# --- point/sphere occlusion (docs/math.md §3) ----------------------------------------------------------

def random_point_sphere(rng, n):
    """Balls o, r in front and points H just outside them (1 to 4 radii from the centre)."""
    r = rng.uniform(0.3, 2.0, n)
    o = np.column_stack([rng.uniform(-1, 1, (n, 2)), np.ones(n)]) * (rng.uniform(1.5, 8, n) * r)[:, None]
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    H = o + (r * rng.uniform(1.0001, 4.0, n))[:, None] * d
    return o, r, H


def test_point_sphere_exact_rule_matches_segment_ball_distance():
    """hidden <=> separation(H, o) < 0 and |H|^2 > o.H (docs/math.md §3), vs dist(o, [0, H]) < r."""
    rng = np.random.default_rng(12)
    o, r, H = random_point_sphere(rng, 20000)
    keep = H[:, 2] > 0
    o, r, H = o[keep], r[keep], H[keep]
    sep = many(SEP, o, r, H, 0.0)
    hidden_rule = (sep < 0) & (np.einsum("ij,ij->i", H, H) > np.einsum("ij,ij->i", o, H))
    seg = np.array([segment_ball_distance(a, b) for a, b in zip(o, H)])
    clear = (np.abs(seg - r) > 1e-9) & (np.abs(sep) > 1e-9)
    truth = seg < r
    assert truth[clear].sum() > 500 and (~truth[clear]).sum() > 500
    assert np.array_equal(hidden_rule[clear], truth[clear])


def test_point_cone_margin_is_the_ray_test_and_conservative():
    """g_p > 0 <=> the ray through H misses the ball (H's image off the blob); never hidden."""
    rng = np.random.default_rng(13)
    o, r, H = random_point_sphere(rng, 20000)
    keep = H[:, 2] > 0
    o, r, H = o[keep], r[keep], H[keep]
    g = many(CONE, o, r, H, 0.0, 0.0)
    ray = np.array([ray_ball_distance(a, b) for a, b in zip(o, H)])
    seg = np.array([segment_ball_distance(a, b) for a, b in zip(o, H)])
    clear = np.abs(ray - r) > 1e-9
    assert np.array_equal((g > 0)[clear], (ray > r)[clear])
    assert not np.any((g > 0) & (seg < r))


def test_paper_eq19_is_neither_necessary_nor_sufficient():
    """docs/math.md §3's two examples: (19) holds for a hidden point, fails for a visible one."""
    o, r = np.array([0.0, 0.0, 2.0]), 1.0
    # Not sufficient: H outside the ball, (19) holds, but the segment crosses the ball.
    H = 2.1 * np.array([np.sin(np.radians(29)), 0.0, np.cos(np.radians(29))])
    assert np.linalg.norm(H - o) > r
    assert float(EQ19(o, H)) > 0
    assert segment_ball_distance(o, H) < r
    assert float(SEP(o, r, H, 0.0)) < 0 and float(CONE(o, r, H, 0.0, 0.0)) < 0  # ours: not clear
    # Not necessary: H visible (50 deg off axis > beta = 30 deg), (19) fails.
    H = np.array([3.0, 0.0, 2.5])
    assert float(EQ19(o, H)) < 0
    assert segment_ball_distance(o, H) > r and ray_ball_distance(o, H) > r
    assert float(SEP(o, r, H, 0.0)) == pytest.approx(np.degrees(np.arctan2(3, 2.5)) - 30.0, abs=1e-9)


# --- obstacles -----------------------------------------------------------------------------------

def random_boxes(rng, n):
    for _ in range(n):
        yield rng.normal(size=3) * 5, rng.uniform(0.5, 6.0, 3), Rotation.random(random_state=rng).as_matrix()


def test_box_distance_matches_brute_force_sampling_rotated_boxes(record_error):
    """Signed distance to rotated boxes vs the nearest of ~20k surface samples (and inside test)."""
    rng = np.random.default_rng(14)
    spacing = 0.05
    worst = 0.0
    for c, size, R in random_boxes(rng, 12):
        pts = np.vstack([c + rng.normal(size=(30, 3)) * 4,  # mostly outside
                         c + (rng.uniform(-0.5, 0.5, (10, 3)) * size) @ R.T])  # inside
        d = np.array([float(BOX(p, c, 0.5 * size, R)) for p in pts])
        s = sampled_box_distance(pts, c, size, R, spacing)
        inside = box_contains(pts, c, size, R)
        assert np.array_equal(d < 0, inside)
        # Outside: the samples bound the distance from above; inside, from below (in magnitude).
        assert np.all(d[~inside] <= s[~inside] + 1e-9) and np.all(s[inside] <= d[inside] + 1e-9)
        err = np.abs(d - s)
        worst = max(worst, float(err.max()))
        assert np.all(err <= spacing / np.sqrt(2) + 1e-9)
    record_error("box_distance vs surface sampling (length)", worst)


def test_box_vertices_and_obstacle_distance():
    rng = np.random.default_rng(15)
    for c, size, R in random_boxes(rng, 5):
        V = cons.box_vertices(c, size, R)
        ref = box_corners(c, size, R)
        assert all(np.min(np.linalg.norm(ref - v, axis=1)) < 1e-12 for v in V)
        p = c + rng.normal(size=3) * 6
        assert cons.obstacle_distance(p, BoxObstacle(c, size, R)) == pytest.approx(
            float(sampled_box_distance(p, c, size, R, 0.05)[0]), abs=0.05 / np.sqrt(2))
    ob = SphereObstacle(np.array([1.0, 2.0, 3.0]), 1.5)
    assert cons.obstacle_distance([1.0, 2.0, 7.0], ob) == pytest.approx(2.5)
    assert cons.obstacle_distance([1.0, 2.5, 3.0], ob) == pytest.approx(-1.0)


def test_separating_plane_clearance_equals_box_distance(record_error):
    """max over planes |n| <= 1 of (n.p - b) with the vertices behind = exact distance (outside)."""
    rng = np.random.default_rng(16)
    worst = 0.0
    for c, size, R in random_boxes(rng, 10):
        V = box_corners(c, size, R)
        for _ in range(3):
            p = c + rng.normal(size=3) * 5
            d = float(BOX(p, c, 0.5 * size, R))
            if d <= 0.05:
                continue
            plane = separating_plane_clearance(p, V)
            worst = max(worst, abs(plane - d))
    record_error("separating-plane clearance vs box_distance (length)", worst)
    assert worst < 1e-6


# --- obstacles hiding the target (viewing cones) ---------------------------------------------------

def _sight_fn(obstacle: str) -> ca.Function:
    """(apex, c, r, obstacle centre, half sizes or radius, R) -> sight_clearance, numeric."""
    apex, c, r, oc = (ca.SX.sym(n, k) for n, k in [("apex", 3), ("c", 3), ("r", 1), ("oc", 3)])
    if obstacle == "box":
        half, R = ca.SX.sym("half", 3), ca.SX.sym("R", 3, 3)
        d = cons.sight_clearance(apex, c, r, lambda x: cons.box_distance(x, oc, half, R))
        return ca.Function("sight_box", [apex, c, r, oc, half, R], [d])
    ro = ca.SX.sym("ro")
    d = cons.sight_clearance(apex, c, r, lambda x: cons.ball_distance(x, oc, ro))
    return ca.Function("sight_ball", [apex, c, r, oc, ro], [d])


SIGHT_BOX, SIGHT_BALL = _sight_fn("box"), _sight_fn("ball")


def _sight_box(apex, c, r, bc, size, R) -> float:
    return float(SIGHT_BOX(apex, c, r, bc, 0.5 * np.asarray(size), R))


def test_sight_clearance_to_rotated_boxes_matches_brute_force(record_error):
    """Distance between a box and hull(camera centre, ball) vs box-surface samples x s samples;
    for a line of sight (r = 0) its sign is the slab test of the segment against the box."""
    rng = np.random.default_rng(17)
    worst = 0.0
    n_hidden = n_clear = 0
    for bc, size, R in random_boxes(rng, 10):
        sampler = BoxSampler(bc, size, R, 0.05)
        for _ in range(4):
            apex = bc + rng.normal(size=3) * 8
            c = bc + rng.normal(size=3) * 8
            r = float(rng.uniform(0, 2.0)) if rng.uniform() < 0.7 else 0.0
            if sampler.distance(apex)[0] <= 0.1 or sampler.distance(c)[0] <= r + 0.1:
                continue  # the camera or the entity inside the box: not a visibility question
            got = _sight_box(apex, c, r, bc, size, R)
            ref = sampler.sight_distance(apex, c, r, steps=4001)
            if ref > 0.05:
                # Sampling overestimates: by <= 0.05/sqrt(2) on the box, <= |c - apex| / 4000 in s.
                assert got <= ref + 1e-9
                assert ref - got <= 0.05 / np.sqrt(2) + np.linalg.norm(c - apex) / 4000 + 1e-6
                worst = max(worst, ref - got)
            if r == 0.0 and abs(got) > 0.05:
                hit = bool(segments_hit_box(apex, c, bc, size, R)[0])
                assert hit == (got < 0)
                n_hidden += hit
                n_clear += not hit
    record_error("sight_clearance vs box/segment sampling (length)", worst)
    assert n_hidden >= 2 and n_clear >= 2


def test_sight_clearance_to_a_ball_matches_the_union_of_balls():
    """hull(apex, B(c, r)) = union over s of B(apex + s (c - apex), s r): distance to a ball
    obstacle = min over s of |o - p(s)| - s r - r_o, here on 20001 values of s."""
    rng = np.random.default_rng(18)
    s = np.linspace(0, 1, 20001)
    for _ in range(40):
        apex, c, o = rng.normal(size=(3, 3)) * 6
        r, ro = rng.uniform(0, 2), rng.uniform(0.3, 2)
        if np.linalg.norm(apex - o) < ro + 0.1 or np.linalg.norm(c - o) < ro + r + 0.1:
            continue
        got = float(SIGHT_BALL(apex, c, r, o, ro))
        P = apex + s[:, None] * (c - apex)
        ref = float(np.min(np.linalg.norm(P - o, axis=1) - s * r - ro))
        assert got == pytest.approx(ref, abs=1e-6)
