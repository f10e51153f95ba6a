"""vsplan.robot against independent models: numpy DH tables of the UR5 and the Panda from their
published parameters, finite differences of FK, and the URDF limits read by plain XML parsing."""


import numpy as np
import pytest

from robot_oracle import dh_jacobian, panda_dh, ur5_dh, urdf_limits
from vsplan.robot import (RobotError, ik_seeds, inverse_kinematics, load_robot, numeric,
                          urdf_path)


def _rot_angle(R):
    """Rotation angle of R, accurate near 0 (arccos of the trace alone is not: ~1e-8)."""
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    return np.arctan2(s, (np.trace(R) - 1) / 2)


@pytest.fixture(scope="module", params=["ur5", "panda"])
def arm(request):
    dh = {"ur5": ur5_dh, "panda": panda_dh}[request.param]
    return request.param, load_robot(request.param), dh


def test_limits_match_the_urdf_xml(arm):
    name, robot, _ = arm
    xml = urdf_limits(name)
    assert set(robot.joints) == set(xml) and robot.n == {"ur5": 6, "panda": 7}[name]
    for j, lo, hi, v in zip(robot.joints, robot.lower, robot.upper, robot.velocity):
        assert (lo, hi, v) == xml[j]


def test_fk_matches_dh_at_1000_random_joint_vectors(arm):
    _, robot, dh = arm
    rng = np.random.default_rng(1)
    Q = rng.uniform(robot.lower, robot.upper, size=(1000, robot.n))
    H = np.array(robot.fk.map(1000)(Q.T)).reshape(4, 1000, 4).transpose(1, 0, 2)
    dp = max(np.linalg.norm(H[k][:3, 3] - dh(Q[k])[:3, 3]) for k in range(1000))
    dr = max(_rot_angle(H[k][:3, :3].T @ dh(Q[k])[:3, :3]) for k in range(1000))
    print(f"max FK error vs DH: {dp:.2e} m, {dr:.2e} rad")
    assert dp < 1e-9 and dr < 1e-9


def test_jacobian_matches_finite_differences_of_fk(arm):
    _, robot, dh = arm
    rng = np.random.default_rng(2)
    h, worst = 1e-6, 0.0
    for _ in range(20):
        q = rng.uniform(robot.lower, robot.upper)
        J = np.array(robot.jacobian(q))
        for i in range(robot.n):
            e = np.zeros(robot.n)
            e[i] = h
            Hp, Hm = np.array(robot.fk(q + e)), np.array(robot.fk(q - e))
            v = (Hp[:3, 3] - Hm[:3, 3]) / (2 * h)
            W = (Hp[:3, :3] - Hm[:3, :3]) / (2 * h) @ np.array(robot.fk(q))[:3, :3].T
            w = np.array([W[2, 1], W[0, 2], W[1, 0]])
            worst = max(worst, np.abs(J[:, i] - np.concatenate([v, w])).max())
    print(f"max |J - FD(FK)|: {worst:.2e}")
    assert worst < 1e-7


def _det_errors(robot, dh, Q):
    """Largest |det(S S^T) - det(J J^T)| / max(det(J J^T), 1e-4) over joint vectors Q, with S
    the robot's joint screws and J the DH Jacobian by central differences."""
    out = 0.0
    for q in Q:
        S, J = np.array(robot.screws(q)), dh_jacobian(dh, q)
        a, b = np.linalg.det(S @ S.T), np.linalg.det(J @ J.T)
        out = max(out, abs(a - b) / max(b, 1e-4))
    return out


def test_joint_screws_keep_the_manipulability_of_the_jacobian(arm):
    """det(S S^T) of the screws in the middle joint's frame is Yoshikawa's det(J J^T)."""
    _, robot, dh = arm
    Q = np.random.default_rng(4).uniform(robot.lower, robot.upper, size=(200, robot.n))
    err = _det_errors(robot, dh, Q)
    print(f"max relative det error vs DH: {err:.2e}")
    assert err < 1e-7  # central differences, h = 1e-6
    assert robot.screws.n_instructions() < robot.jacobian.n_instructions() / 2


def test_joint_screws_with_fixed_joints_inside_the_chain(tmp_path):
    """A fixed joint between two actuated ones is part of the next joint's step."""
    text = urdf_path("panda").read_text()
    text = text.replace('<parent link="panda_link3"/><child link="panda_link4"/>\n'
                        '    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/>',
                        '<parent link="panda_link3b"/><child link="panda_link4"/>\n'
                        '    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>')
    text = text.replace('<link name="panda_link4"/>', '<link name="panda_link3b"/>\n'
                        '  <link name="panda_link4"/>\n  <joint name="split" type="fixed">\n'
                        '    <parent link="panda_link3"/><child link="panda_link3b"/>\n'
                        '    <origin xyz="0.0825 0 0" rpy="0 0 0"/>\n  </joint>')
    assert "panda_link3b" in text and text.count("<joint") == 9
    (tmp_path / "split.urdf").write_text(text)
    robot = load_robot(str(tmp_path / "split.urdf"))
    Q = np.random.default_rng(5).uniform(robot.lower, robot.upper, size=(50, robot.n))
    assert robot.n == 7 and _det_errors(robot, panda_dh, Q) < 1e-7
    assert robot.screws.n_instructions() < robot.jacobian.n_instructions() / 2  # no fallback


def test_numeric_evaluation_is_the_dh_model_and_each_result_a_copy(arm):
    """robot.numeric (IK's FK + Jacobian, the servo's camera kinematics) against the DH model
    and CasADi's own call bit for bit; a result is not overwritten by later calls (a column
    output once came back as a view of the reused buffer)."""
    import casadi as ca

    _, robot, dh = arm
    q_sym = ca.SX.sym("q", robot.n)
    column = ca.Function("p", [q_sym], [robot.fk(q_sym)[:3, 3]])  # a (3, 1) output
    f, g = numeric(robot.fk_jacobian), numeric(column)
    rng = np.random.default_rng(4)
    Q = rng.uniform(robot.lower, robot.upper, size=(50, robot.n))
    (H0, J0), (p0,) = f(Q[0]), g(Q[0])
    for q in Q[1:]:
        H, J = f(q)
        (p,) = g(q)
        assert np.array_equal(H, np.array(robot.fk(q))) and np.array_equal(J, np.array(robot.jacobian(q)))
        assert np.array_equal(p, np.array(column(q))) and H.flags.c_contiguous
        assert np.abs(H - dh(q)).max() < 1e-9
    assert np.abs(H0 - dh(Q[0])).max() < 1e-9 and np.abs(p0.ravel() - dh(Q[0])[:3, 3]).max() < 1e-9
    assert np.array_equal(J0, np.array(robot.jacobian(Q[0])))
    with pytest.raises(ValueError, match="joint values"):  # not FK at (0.3, ..., 0.3)
        f([0.3])
    # structural zeros (a custom kinematics output) come back dense, as np.array(DM) gives them
    sparse = ca.Function("s", [q_sym], [ca.vertcat(q_sym[0], ca.SX(1, 1), q_sym[1] ** 2)])
    assert not sparse.sparsity_out(0).is_dense()
    (v,) = numeric(sparse)(Q[1])
    assert np.array_equal(v, np.array(sparse(Q[1])))


def test_ik_recovers_a_reachable_pose_inside_the_limits(arm):
    _, robot, dh = arm
    rng = np.random.default_rng(3)
    lo, hi = np.array(robot.lower), np.array(robot.upper)
    for _ in range(3):
        q = rng.uniform(lo + 0.1, hi - 0.1)
        T = dh(q)
        res = inverse_kinematics(robot, T, ik_seeds(robot, lo, hi, None), lo, hi)
        assert res.converged and np.all(res.q >= lo) and np.all(res.q <= hi)
        assert np.linalg.norm(dh(res.q)[:3, 3] - T[:3, 3]) < 1e-8


def test_ik_reaches_a_pose_whose_joints_sit_on_a_limit(arm):
    """The step holds a joint at the limit it pushes against (DH FK of the answer is the pose)."""
    _, robot, dh = arm
    rng = np.random.default_rng(11)
    lo, hi = np.array(robot.lower), np.array(robot.upper)
    for k in (1, 3):
        q = rng.uniform(lo + 0.3, hi - 0.3)
        q[k] = hi[k]  # the pose needs joint k exactly at its upper limit
        T = dh(q)
        seed = np.clip(q + 0.2 * rng.standard_normal(robot.n), lo, hi)
        seed[k] = hi[k] - 0.3
        res = inverse_kinematics(robot, T, [seed, *ik_seeds(robot, lo, hi, None)], lo, hi)
        assert res.converged and np.all(res.q >= lo) and np.all(res.q <= hi)
        assert np.linalg.norm(dh(res.q)[:3, 3] - T[:3, 3]) < 1e-8
        assert _rot_angle(dh(res.q)[:3, :3].T @ T[:3, :3]) < 1e-8


def test_ik_reports_how_far_an_unreachable_pose_is():
    robot = load_robot("ur5")
    T = np.eye(4)
    T[:3, 3] = [2.0, 0, 0.5]  # the UR5 reaches about 0.85 m from the shoulder
    lo, hi = np.array(robot.lower), np.array(robot.upper)
    res = inverse_kinematics(robot, T, ik_seeds(robot, lo, hi, None, count=4), lo, hi)
    assert not res.converged and res.position_error > 1.0


def test_any_urdf_path_and_clear_errors(tmp_path):
    robot = load_robot(str(urdf_path("panda")))  # a path: the flange is the deepest leaf
    assert robot.tool == "panda_link8" and robot.n == 7
    with pytest.raises(RobotError, match="cannot read the URDF"):
        load_robot(str(tmp_path / "missing.urdf"))
    with pytest.raises(RobotError, match="no link 'flange'"):
        load_robot("ur5", tool="flange")
