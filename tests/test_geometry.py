"""vsplan.geometry against independent references: scipy's Rotation and matrix exponential,
the explicit Cayley inverse (I - [q]x)^-1 (I + [q]x), q = tan(theta/2) u, many small
first-order motion steps, and homogeneous-matrix algebra for poses."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from oracles import moved_point, se3_exp
from vsplan.geometry import (
    Pose,
    camera_from_parent,
    camera_from_parent_arrays,
    cayley_from_matrix,
    check_rotation,
    compose,
    compose_arrays,
    integrate_twist,
    invert,
    matrix_from_cayley,
    matrix_from_rotvec,
    motion_from_twist,
    parent_from_camera_arrays,
    pose_error,
    relative,
    rotation_angle,
    rotvec_from_matrix,
    skew,
    vee,
)


def unit_vectors(rng, n: int) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def random_rotations(rng, n: int) -> np.ndarray:
    return Rotation.from_quat(rng.normal(size=(n, 4))).as_matrix()


def random_pose(rng) -> Pose:
    return Pose(random_rotations(rng, 1)[0], rng.uniform(-10, 10, 3))


def assert_in_so3(R, tol=1e-14):
    assert np.max(np.abs(R.T @ R - np.eye(3))) < tol
    assert abs(np.linalg.det(R) - 1.0) < tol


def test_skew_and_vee():
    rng = np.random.default_rng(20)
    for v, u in rng.normal(size=(50, 2, 3)):
        assert np.allclose(skew(v) @ u, np.cross(v, u), rtol=0, atol=1e-14)
        assert np.array_equal(vee(skew(v)), v)
    v = ca.SX.sym("v", 3)
    f = ca.Function("f", [v], [skew(v)])
    x = rng.normal(size=3)
    assert np.array_equal(np.array(f(x)), skew(x))


# Angles: random, tiny (both sides of the series switch at 1e-6), near and exactly pi
# (both sides of the near-pi branch at cos = -0.8).
ANGLES = (
    list(np.random.default_rng(21).uniform(0, np.pi, 30))
    + [0.0, 1e-15, 1e-12, 1e-9, 1e-7, 1e-6 * (1 - 1e-9), 1e-6 * (1 + 1e-9), 1e-5, 1e-3]
    + [np.arccos(-0.8) - 1e-12, np.arccos(-0.8) + 1e-12]
    + [np.pi - d for d in (1e-1, 1e-3, 1e-5, 1e-8, 1e-10, 1e-12, 1e-15)]
)


@pytest.mark.parametrize("theta", ANGLES)
def test_exp_log_round_trip(theta, record_error):
    rng = np.random.default_rng(int(theta * 1e6) % 2**32)
    for u in unit_vectors(rng, 20):
        r = theta * u
        R = matrix_from_rotvec(r)
        ref = Rotation.from_rotvec(r).as_matrix()
        e_exp = np.max(np.abs(R - ref))
        assert_in_so3(R)
        r_back = rotvec_from_matrix(R)
        e_log = np.linalg.norm(r_back - r)
        e_angle = abs(rotation_angle(R) - theta)
        record_error("exp vs scipy Rotation", e_exp)
        record_error("log(exp(r)) - r, |r| < pi", e_log)
        assert e_exp < 1e-15 and e_log < 5e-15 and e_angle < 5e-15
        assert np.max(np.abs(scipy.linalg.expm(skew(r)) - R)) < 1e-14


def test_log_exp_round_trip_random_rotations(record_error):
    for R in random_rotations(np.random.default_rng(22), 500):
        r = rotvec_from_matrix(R)
        assert np.linalg.norm(r) <= np.pi
        e = np.max(np.abs(matrix_from_rotvec(r) - R))
        record_error("exp(log(R)) - R", e)
        assert e < 1e-15 * 5


def test_log_at_exactly_pi():
    """At theta = pi both +-pi u are valid; the result must be one of them, exactly."""
    rng = np.random.default_rng(23)
    cases = list(unit_vectors(rng, 30)) + [np.eye(3)[i] for i in range(3)]
    for u in cases:
        R = 2.0 * np.outer(u, u) - np.eye(3)  # rotation by pi about u, built without exp
        r = rotvec_from_matrix(R)
        assert abs(np.linalg.norm(r) - np.pi) < 1e-15 * 4
        assert min(np.linalg.norm(r - np.pi * u), np.linalg.norm(r + np.pi * u)) < 1e-14
        assert np.max(np.abs(matrix_from_rotvec(r) - R)) < 1e-15 * 4


@pytest.mark.parametrize(
    "R,match",
    [
        (np.diag([1.0, 1.0, -1.0]), "det = -1"),
        (2.0 * np.eye(3), "expected a rotation matrix"),
        (np.eye(3) + 1e-3, "expected a rotation matrix"),
        (np.eye(2), r"\(3, 3\) rotation matrix"),
        (np.full((3, 3), np.nan), "non-finite"),
    ],
)
def test_non_rotations_are_rejected(R, match):
    for fn in (check_rotation, rotvec_from_matrix, cayley_from_matrix, rotation_angle,
               lambda M: Pose(M, np.zeros(3))):
        with pytest.raises(ValueError, match=match):
            fn(R)


def test_bad_vectors_are_rejected():
    with pytest.raises(ValueError, match="rotation vector must be 3 finite numbers"):
        matrix_from_rotvec([0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="Cayley vector must be 3 finite numbers"):
        matrix_from_cayley([1.0, 2.0])
    with pytest.raises(ValueError, match="pose t must be 3 finite numbers"):
        Pose(np.eye(3), [0.0, 0.0])
    with pytest.raises(ValueError, match="twist must be 6 finite numbers"):
        motion_from_twist([0.0] * 5, 1.0)
    with pytest.raises(ValueError, match="twist must be 6 finite numbers"):
        motion_from_twist([0, 0, 0, 0, np.inf, 0], 1.0)


# --- Cayley (docs/math.md §6) -------------------------------------------------------------------------

def test_cayley_matrix_is_rotation_and_inverse_formula(record_error):
    rng = np.random.default_rng(24)
    qs = list(rng.normal(size=(300, 3)) * rng.uniform(0, 5, (300, 1))) + [np.zeros(3), 1e-9 * np.ones(3)]
    for q in qs:
        R = matrix_from_cayley(q)
        assert_in_so3(R, tol=1e-14)
        # Explicit inverse of eq (26): R = (I - [q]x)^-1 (I + [q]x).
        ref = np.linalg.solve(np.eye(3) - skew(q), np.eye(3) + skew(q))
        # q = tan(theta/2) u: the same rotation as exp(2 atan(|q|) q/|q|).
        nq = np.linalg.norm(q)
        ref_exp = Rotation.from_rotvec(2 * np.arctan(nq) * q / nq if nq > 0 else q).as_matrix()
        e = max(np.max(np.abs(R - ref)), np.max(np.abs(R - ref_exp)))
        record_error("Cayley R(q) vs (I-[q]x)^-1(I+[q]x) and exp", e)
        assert e < 1e-14


@pytest.mark.parametrize("theta", [0.0, 1e-9, 1e-4, 0.5, 1.5, 2.5, 3.0, np.pi - 1e-3, np.pi - 1e-6])
def test_cayley_vector_is_tan_half_angle_times_axis(theta, record_error):
    rng = np.random.default_rng(25)
    for u in unit_vectors(rng, 30):
        R = Rotation.from_rotvec(theta * u).as_matrix()
        q = cayley_from_matrix(R)
        q_ref = np.tan(theta / 2.0) * u
        # Conditioning: a rounding of R moves theta by ~1e-16, so q by ~1e-16 / (pi - theta)^2.
        tol = 1e-14 * (1.0 + np.linalg.norm(q_ref) ** 2)
        e = np.linalg.norm(q - q_ref) / max(1.0, np.linalg.norm(q_ref))
        record_error("Cayley q vs tan(theta/2) u (rel)", e)
        assert np.linalg.norm(q - q_ref) < tol
        # Round trip R -> q -> R.
        assert np.max(np.abs(matrix_from_cayley(q) - R)) < 1e-14 * (1.0 + np.linalg.norm(q_ref))
        # Eq (26) itself: [q]x (R + I) = R - I.
        assert np.allclose(skew(q) @ (R + np.eye(3)), R - np.eye(3), rtol=0, atol=1e-13 * (1 + np.linalg.norm(q)))


def test_cayley_at_pi_is_rejected():
    rng = np.random.default_rng(26)
    for u in unit_vectors(rng, 10):
        for R in (2.0 * np.outer(u, u) - np.eye(3), matrix_from_rotvec(np.pi * u)):
            with pytest.raises(ValueError, match="rotation of pi rad has no Cayley vector"):
                cayley_from_matrix(R)


def test_cayley_symbolic_equals_numeric():
    q = ca.SX.sym("q", 3)
    f = ca.Function("f", [q], [matrix_from_cayley(q)])
    x = np.array([0.3, -1.2, 2.0])
    assert np.allclose(np.array(f(x)), matrix_from_cayley(x), rtol=0, atol=1e-15)


# --- poses and SE(3) motion ----------------------------------------------------------------------

def test_compose_invert_relative_identities():
    rng = np.random.default_rng(27)
    for _ in range(100):
        a, b, c = random_pose(rng), random_pose(rng), random_pose(rng)
        assert np.allclose(compose(a, b).matrix(), a.matrix() @ b.matrix(), atol=1e-13)
        assert np.allclose(invert(a).matrix(), np.linalg.inv(a.matrix()), atol=1e-13)
        assert np.allclose(compose(compose(a, b), c).matrix(), compose(a, compose(b, c)).matrix(), atol=1e-12)
        assert np.allclose(compose(a, invert(a)).matrix(), np.eye(4), atol=1e-13)
        assert np.allclose(compose(Pose.identity(), a).matrix(), a.matrix(), atol=0)
        rel = relative(a, b)
        assert np.allclose(compose(a, rel).matrix(), b.matrix(), atol=1e-12)
        assert np.allclose(rel.matrix(), np.linalg.inv(a.matrix()) @ b.matrix(), atol=1e-12)
        # A parent-frame point in camera coordinates: R^T (P - t) = (T^-1 P) (docs/design.md §3).
        P = rng.uniform(-10, 10, (5, 3))
        ref = (np.linalg.inv(a.matrix()) @ np.column_stack([P, np.ones(5)]).T).T[:, :3]
        assert np.allclose(camera_from_parent(a, P), ref, atol=1e-12)
        assert np.allclose(camera_from_parent(a, P[0]), ref[0], atol=1e-12)
        # The camera centre is t: it is the origin of camera coordinates.
        assert np.allclose(camera_from_parent(a, a.t), 0.0, atol=1e-12)
    assert pose_error(Pose.identity(), Pose.from_rotvec([0, 0, np.radians(10)], [0, 3, 4])) == pytest.approx((10.0, 5.0))


def test_stacked_pose_arrays_agree_with_one_pose_at_a_time():
    """compose_arrays, camera_from_parent_arrays and parent_from_camera_arrays on k poses at
    once equal compose / camera_from_parent pose by pose and the 4x4 homogeneous products,
    with either side of compose one pose or k; parent_from_camera undoes camera_from_parent."""
    rng = np.random.default_rng(31)
    k = 40
    poses = [random_pose(rng) for _ in range(k)]
    others = [random_pose(rng) for _ in range(k)]
    one = random_pose(rng)
    R, t = np.array([p.R for p in poses]), np.array([p.t for p in poses])
    Ro, to = np.array([p.R for p in others]), np.array([p.t for p in others])
    P = rng.uniform(-10, 10, (6, 3))
    cases = {"k with k": (compose_arrays(R, t, Ro, to), list(zip(poses, others))),
             "one with k": (compose_arrays(one.R, one.t, Ro, to), [(one, b) for b in others]),
             "k with one": (compose_arrays(R, t, one.R, one.t), [(a, one) for a in poses])}
    for name, ((Rc, tc), pairs) in cases.items():
        assert Rc.shape == (k, 3, 3) and tc.shape == (k, 3), name
        for i, (a, b) in enumerate(pairs):
            c = compose(a, b)
            assert np.allclose(Rc[i], c.R, rtol=0, atol=1e-14), name
            assert np.allclose(tc[i], c.t, rtol=0, atol=1e-12), name
            H = a.matrix() @ b.matrix()
            assert np.allclose(Rc[i], H[:3, :3], atol=1e-14) and np.allclose(tc[i], H[:3, 3], atol=1e-12)
    C = camera_from_parent_arrays(R, t, P)
    assert C.shape == (k, 6, 3)
    for i, a in enumerate(poses):
        assert np.allclose(C[i], camera_from_parent(a, P), rtol=0, atol=1e-12)
        ref = (a.matrix() @ np.column_stack([P, np.ones(6)]).T).T[:, :3]  # camera -> parent
        assert np.allclose(parent_from_camera_arrays(R, t, P)[i], ref, rtol=0, atol=1e-12)
    back = np.array([parent_from_camera_arrays(R[i:i + 1], t[i:i + 1], C[i])[0] for i in range(k)])
    assert np.allclose(back, P[None], rtol=0, atol=1e-12)
    # one pose, R (3, 3) and t (3,): the k = 1 stack, not a broadcast of t's three numbers
    assert np.allclose(camera_from_parent_arrays(one.R, one.t, P), camera_from_parent(one, P)[None],
                       rtol=0, atol=1e-12)
    assert np.allclose(parent_from_camera_arrays(one.R, one.t, camera_from_parent(one, P)), P[None],
                       rtol=0, atol=1e-12)


TWISTS = (
    list(np.random.default_rng(28).normal(size=(20, 6)) * [1, 1, 1, 0.8, 0.8, 0.8])
    + [np.array([1.0, -2.0, 0.5, 0.0, 0.0, 0.0]), np.array([0.3, 0.1, -0.2, 1e-8, -2e-8, 5e-9]),
       np.array([0.0, 0.0, 0.0, 0.0, 0.0, 2.9]), np.array([1.0, 0.0, 0.0, 0.0, 3.0, 0.0])]
)


@pytest.mark.parametrize("twist", TWISTS)
def test_motion_from_twist_matches_matrix_exponential(twist, record_error):
    for dt in (1e-3, 0.4, 1.0):
        T = motion_from_twist(twist, dt).matrix()
        e = np.max(np.abs(T - se3_exp(twist, dt)))
        record_error("SE(3) exp vs scipy expm", e)
        assert e < 1e-13


@pytest.mark.parametrize("twist", TWISTS[:6] + TWISTS[-4:])
def test_integrate_twist_matches_many_small_steps(twist, record_error):
    """First-order steps R <- R exp([w] h), t <- t + R v h converge to integrate_twist as O(h);
    Richardson extrapolation of N and 2N steps removes the O(h) term."""
    rng = np.random.default_rng(29)
    start = random_pose(rng)
    T_exact = integrate_twist(start, twist, 1.0).matrix()

    def euler(n):
        R, t, h = start.R.copy(), start.t.copy(), 1.0 / n
        step = Rotation.from_rotvec(np.asarray(twist[3:]) * h).as_matrix()
        for _ in range(n):
            t = t + R @ twist[:3] * h
            R = R @ step
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        return T

    T1, T2 = euler(1000), euler(2000)
    e1, e2 = np.max(np.abs(T1 - T_exact)), np.max(np.abs(T2 - T_exact))
    e_rich = np.max(np.abs(2 * T2 - T1 - T_exact))
    record_error("integrate_twist vs 2000 Euler steps", e2)
    record_error("integrate_twist vs Richardson(1000, 2000 steps)", e_rich)
    assert e2 < 5e-3 * np.linalg.norm(twist[:3]) + 1e-12
    if e1 > 1e-10:  # first order: halving the step halves the error
        assert 1.9 < e1 / e2 < 2.1
    assert e_rich < 0.01 * e1 + 1e-10  # the O(h) term is gone: what is left is O(h^2)
    # Group property: n exact sub-steps compose to the whole motion.
    pose = start
    for _ in range(10):
        pose = integrate_twist(pose, twist, 0.1)
    assert np.max(np.abs(pose.matrix() - T_exact)) < 1e-12


@pytest.mark.parametrize("twist", TWISTS[:5])
def test_static_point_moves_as_minus_v_minus_w_cross_p(twist):
    """A world point seen from the moved camera matches the oracle's exact motion, and its
    velocity at dt -> 0 is -v - w x P (docs/design.md §3)."""
    rng = np.random.default_rng(30)
    start, Pw = random_pose(rng), rng.uniform(-5, 5, 3)
    P0 = camera_from_parent(start, Pw)
    for dt in (0.1, 0.7):
        P1 = camera_from_parent(integrate_twist(start, twist, dt), Pw)
        assert np.allclose(P1, moved_point(P0, twist, dt), atol=1e-12)
    h = 1e-6
    vel = (camera_from_parent(integrate_twist(start, twist, h), Pw)
           - camera_from_parent(integrate_twist(start, twist, -h), Pw)) / (2 * h)
    assert np.allclose(vel, -twist[:3] - np.cross(twist[3:], P0), atol=1e-8)


def test_first_non_rotation_agrees_with_check_rotation():
    """The vectorised pass over a stack of matrices refuses exactly what check_rotation refuses
    (orthogonality and determinant within 1e-6, finite), and names the first such index."""
    from vsplan.geometry import check_rotation, first_non_rotation

    rng = np.random.default_rng(8)
    Rs = Rotation.random(300, random_state=9).as_matrix()
    for k, scale in zip(range(0, 300, 3), np.geomspace(1e-9, 1e-4, 100)):
        Rs[k] = Rs[k] + scale * rng.normal(size=(3, 3))  # some inside the tolerance, some not
    Rs[200] = -Rs[200]  # a reflection
    Rs[250, 1, 2] = np.nan
    # the definition, in plain numpy (independent of geometry's shared defect helper)
    expected = [k for k, R in enumerate(Rs) if not np.all(np.isfinite(R))
                or np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or abs(np.linalg.det(R) - 1) > 1e-6]
    refused = []
    for k, R in enumerate(Rs):
        try:
            check_rotation(R)
        except ValueError:
            refused.append(k)
    assert refused == expected
    assert 0 < len(refused) < 150 and {200, 250} <= set(refused)
    assert first_non_rotation(Rs) == refused[0]
    keep = np.setdiff1d(np.arange(300), refused)
    assert first_non_rotation(Rs[keep]) is None
    assert first_non_rotation(Rs[refused[-1]:]) == 0
