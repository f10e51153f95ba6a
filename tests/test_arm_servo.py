"""Execution through the arm (vsplan.arm_servo): joints.csv against the URDF and an independent FK.

Two solves of a UR5 scene whose shoulder pan starts wound up (q1 = 6.1 rad) with F* further
round the base, planned as a free camera: the plan takes q1 past its limit and the tracked run
must stop there and fail, naming the joint; and with q1 wound back by 2pi (the same camera
pose) and speed_scale 0.5, where tracking succeeds and plain IBVS asks for more than the
allowed joint speeds. The limits come from the URDF read here with
xml.etree, the camera pose from the DH tables of tests/robot_oracle.py, the Jacobian is checked
against central differences of that DH FK: nothing of vsplan's kinematics is reused.
"""

import copy
import csv
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from robot_oracle import panda_dh, panda_frames, ur5_dh, urdf_limits
from robot_scenes import UR5_FILE, ur5_q1_data
from vsplan.arm_servo import camera_kinematics
from vsplan.geometry import Pose, matrix_from_rotvec
from vsplan.pipeline import solve
from vsplan.plots import arm_points, arm_poses, figure_names, load_outputs
from vsplan.results import summary_table
from vsplan.scenario import load_scenario, scenario_from_dict
from vsplan.spec import load_yaml

ROOT = Path(__file__).resolve().parents[1]
PANDA_FILE = ROOT / "scenarios" / "panda_sphere_points.yaml"


def read_csv(path: Path) -> dict:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "phase"}


def _homogeneous(R, t) -> np.ndarray:
    H = np.eye(4)
    H[:3, :3], H[:3, 3] = R, t
    return H


def _solve(scenario, out: Path) -> dict:
    res = solve(scenario, out, progress=None)
    return {"out": out, "result": res, "json": res.to_dict(), "data": None}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """'stop': the q1 scene; 'ok': q1 wound back by 2pi, speed_scale 0.5; 'joint': the shipped
    scene and its joint-space plan."""
    data = ur5_q1_data()
    wound = copy.deepcopy(data)
    wound["robot"]["q_initial"][0] -= 2 * math.pi
    wound["robot"]["speed_scale"] = 0.5
    out = {}
    shipped = load_yaml(UR5_FILE.read_text())  # planned in joint space (the wrist unwinds)
    for name, d in (("stop", data), ("ok", wound), ("joint", shipped)):
        run = _solve(scenario_from_dict(d, str(UR5_FILE)), tmp_path_factory.mktemp(name))
        out[name] = dict(run, data=d)
    return out


@pytest.mark.parametrize("name", ["stop", "ok", "joint"])
@pytest.mark.parametrize("file", ["joints.csv", "baseline_joints.csv"])
def test_joint_trajectory_stays_inside_the_urdf_limits_sample_by_sample(runs, name, file):
    run = runs[name]
    arm = run["json"]["tracking" if file == "joints.csv" else "baseline"]["arm"]
    limits = urdf_limits("ur5")
    assert arm["joints"] == list(limits)  # q1..q6 are the URDF's revolute joints in order
    margin = run["data"]["robot"]["joint_margin"]
    scale = run["data"]["robot"].get("speed_scale", 1.0)
    cols = read_csv(run["out"] / file)
    assert len(cols["t"]) > 2
    worst = np.inf
    for i, (lo, hi, vel) in enumerate(limits.values()):
        q, dq = cols[f"q{i + 1}"], cols[f"dq{i + 1}"]
        assert np.all(q >= lo + margin) and np.all(q <= hi - margin), (name, file, i)
        assert np.all(np.abs(dq) <= vel * scale * (1 + 1e-12)), (name, file, i)
        worst = min(worst, float(np.min(q - lo - margin)), float(np.min(hi - margin - q)))
    # result.json's executed joint margin is the same number
    which = "tracking" if file == "joints.csv" else "baseline"
    assert abs(run["json"][which]["min_margin"]["joint"] - worst) < 1e-12
    if name == "ok" and file == "baseline_joints.csv":  # plain IBVS asked for more: slowed
        assert arm["speed_limited"]["max_requested_ratio"] > 1.0
        assert max(np.max(np.abs(cols[f"dq{i + 1}"]) / (v[2] * scale))
                   for i, v in enumerate(limits.values())) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("name", ["stop", "ok"])
def test_joint_rates_are_the_finite_differences_of_the_joints(runs, name):
    cols = read_csv(runs[name]["out"] / "joints.csv")
    t = cols["t"]
    for i in range(6):
        q, dq = cols[f"q{i + 1}"], cols[f"dq{i + 1}"]
        assert np.max(np.abs(np.diff(q) / np.diff(t) - dq[:-1])) < 1e-10
        assert dq[-1] == 0.0  # the last row carries no command


@pytest.mark.parametrize("name", ["stop", "ok", "joint"])
@pytest.mark.parametrize("which", ["tracking", "baseline"])
def test_executed_camera_pose_is_the_dh_fk_of_the_joint_columns(runs, name, which, record_error):
    run = runs[name]
    r = run["data"]["robot"]
    base = _homogeneous(matrix_from_rotvec(r["base"]["rotvec"]), r["base"]["t"])
    he = _homogeneous(matrix_from_rotvec(r["hand_eye"]["rotvec"]), r["hand_eye"]["t"])
    poses = read_csv(run["out"] / f"{which}.csv")
    joints = read_csv(run["out"] / ("joints.csv" if which == "tracking" else
                                    "baseline_joints.csv"))
    assert np.array_equal(poses["t"], joints["t"])
    worst_t = worst_r = 0.0
    for k in range(len(poses["t"])):
        H = ur5_dh([joints[f"q{i + 1}"][k] for i in range(6)])
        H[:3, 3] *= 1000.0  # the DH table is in metres, the scene in mm
        C = base @ H @ he
        t = np.array([poses[c][k] for c in ("tx", "ty", "tz")])
        R = np.array([[poses[f"r{i}{j}"][k] for j in (1, 2, 3)] for i in (1, 2, 3)])
        worst_t = max(worst_t, float(np.max(np.abs(t - C[:3, 3]))))
        worst_r = max(worst_r, float(np.max(np.abs(R - C[:3, :3]))))
    record_error("executed camera centre vs DH FK of joints.csv (mm)", worst_t)
    assert worst_t < 1e-9 and worst_r < 1e-12


def test_a_joint_limit_hit_fails_the_run_naming_the_joint(runs):
    run = runs["stop"]
    d = run["json"]
    lo, hi, _ = urdf_limits("ur5")["shoulder_pan_joint"]
    upper = hi - run["data"]["robot"]["joint_margin"]
    assert d["status"] == "tracking_failed"
    assert d["reason"].startswith("joint q1 (shoulder_pan_joint) upper limit")
    assert "protective stop" in d["reason"]
    dt = d["tracking"]["options"]["dt"]
    for which, file in (("tracking", "joints.csv"), ("baseline", "baseline_joints.csv")):
        arm = d[which]["arm"]
        assert not d[which]["success"] and arm["outcome"] == "joint_limit"
        stop = arm["stop"]
        assert (stop["joint"], stop["side"], stop["constraint"]) == (
            "shoulder_pan_joint", "upper", "joint q1 upper")
        cols = read_csv(run["out"] / file)
        # the arm stopped at its last row, and the refused rate would have crossed the limit
        assert stop["time_s"] == cols["t"][-1] and stop["q"] == cols["q1"][-1]
        assert cols["q1"][-1] <= upper < cols["q1"][-1] + stop["dq"] * dt
    table = summary_table(run["result"])
    assert "limit q1" in table and "execution arm: joint q1 (shoulder_pan_joint)" in table


def test_wound_back_arm_tracks_the_same_plan_to_success(runs):
    d = runs["ok"]["json"]
    assert d["status"] == "success" and d["robot"]["satisfied"]
    assert d["tracking"]["arm"]["outcome"] == "ok" and d["tracking"]["arm"]["stop"] is None


def test_a_joint_plan_is_tracked_through_the_arm_and_drawn_from_plan_csv(runs):
    run = runs["joint"]
    d = run["json"]
    assert d["robot"]["plan_used"] == "joints" and d["status"] == "success"
    assert d["tracking"]["arm"]["stop"] is None
    assert "plan_joints.csv" not in d["files"]  # a joint plan's q1..qn are in plan.csv
    o = load_outputs(run["out"])
    plan = read_csv(run["out"] / "plan.csv")
    w, Q = o.joints["plan"]
    assert np.array_equal(w, plan["w"]) and np.array_equal(Q[:, 5], plan["q6"])
    assert Q[0].tolist() == run["data"]["robot"]["q_initial"]  # q(0) = q_initial


def test_camera_jacobian_is_the_derivative_of_the_dh_camera_pose(record_error):
    # Panda (7 joints) with a turned, offset base and camera: the composed kinematics of
    # arm_servo against central differences of the DH camera pose, camera frame, metres
    sc = load_scenario(PANDA_FILE)
    spec = replace(sc.robot, base=Pose(matrix_from_rotvec([0.1, -0.3, 0.2]), [0.5, -0.2, 0.1]),
                   hand_eye=Pose(matrix_from_rotvec([0.4, 0.2, -0.6]), [0.2, 0.05, 0.1]))
    from vsplan.arm import kinematics

    fn = camera_kinematics(spec, kinematics(spec))
    base = _homogeneous(spec.base.R, spec.base.t)
    he = _homogeneous(spec.hand_eye.R, spec.hand_eye.t)

    def cam(q):
        return base @ panda_dh(q) @ he  # the scene is in metres

    rng = np.random.default_rng(4)
    h, worst, worst_pose = 1e-6, 0.0, 0.0
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, 7)
        R, t, J = (np.array(x) for x in fn(q))
        C = cam(q)
        worst_pose = max(worst_pose, float(np.max(np.abs(C[:3, 3] - t.ravel()))),
                         float(np.max(np.abs(C[:3, :3] - R))))
        for i in range(7):
            e = np.zeros(7)
            e[i] = h
            dC = (cam(q + e) - cam(q - e)) / (2 * h)
            v = C[:3, :3].T @ dC[:3, 3]
            W = C[:3, :3].T @ dC[:3, :3]
            omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
            worst = max(worst, float(np.max(np.abs(np.concatenate([v, omega]) - J[:, i]))))
    record_error("camera Jacobian vs central differences of DH FK", worst)
    assert worst_pose < 1e-12 and worst < 1e-7


def test_the_drawn_arm_is_the_dh_frames_and_ends_at_the_camera():
    sc = load_scenario(PANDA_FILE)
    q = np.array(sc.robot.q_initial) + 0.3
    P = arm_points(sc.robot, q)
    frames = panda_frames(q)
    expect = np.vstack([np.zeros(3), [F[:3, 3] for F in frames]])  # link0, links 1-7, flange
    assert np.max(np.abs(P[:-1] - expect)) < 1e-12
    cam = panda_dh(q) @ _homogeneous(sc.robot.hand_eye.R, sc.robot.hand_eye.t)
    assert np.max(np.abs(P[-1] - cam[:3, 3])) < 1e-12


def test_figures_have_the_joints_and_the_arm_from_the_saved_files(runs):
    o = load_outputs(runs["stop"]["out"])
    assert "joints" in figure_names(o)
    assert set(o.joints) == {"plan", "tracking", "baseline"}
    arms = arm_poses(o)
    first = read_csv(runs["stop"]["out"] / "tracking.csv")
    assert len(arms) == 4 and arms[0][0] == "0"  # t = 0 first
    assert np.max(np.abs(arms[0][1][-1] - [first[c][0] for c in ("tx", "ty", "tz")])) < 1e-9


def test_damped_least_squares_is_exact_away_from_singularities_and_bounded_at_them():
    # UR5 camera Jacobian from central differences of the DH table (independent), metres
    from vsplan.arm_servo import DAMPING_MAX, SINGULAR_EPS, dls_rates

    assert SINGULAR_EPS == DAMPING_MAX  # then every gain sigma/(sigma^2 + lambda^2) <= 1/eps

    def jac(q, h=1e-6):
        J = np.zeros((6, 6))
        C = ur5_dh(q)
        for i in range(6):
            e = np.zeros(6)
            e[i] = h
            dC = (ur5_dh(q + e) - ur5_dh(q - e)) / (2 * h)
            W = C[:3, :3].T @ dC[:3, :3]
            J[:, i] = np.concatenate([C[:3, :3].T @ dC[:3, 3], [W[2, 1], W[0, 2], W[1, 0]]])
        return J

    rng = np.random.default_rng(2)
    v = rng.normal(size=6) * 0.1
    regular = jac(np.array([0.3, -1.2, 1.5, -1.0, 1.2, 0.4]))
    assert np.linalg.svd(regular, compute_uv=False)[-1] > SINGULAR_EPS
    dq = dls_rates(np.linalg.svd(regular, full_matrices=False), v)
    assert np.max(np.abs(regular @ dq - v)) < 1e-9  # no damping: the exact solution
    singular = jac(np.array([0.3, -1.2, 1.5, -1.0, 1e-7, 0.4]))  # wrist singularity, q5 = 0
    dq = dls_rates(np.linalg.svd(singular, full_matrices=False), v)
    assert np.linalg.norm(dq) <= np.linalg.norm(v) / SINGULAR_EPS * (1 + 1e-9)
    assert np.linalg.norm(np.linalg.pinv(singular) @ v) > 1e3 * np.linalg.norm(dq)


def test_a_redundant_arm_tracks_the_planned_joints_without_changing_the_camera_twist():
    # Panda (7 joints): the null-space term moves the joints towards q_ref and leaves the
    # camera twist as it is; the camera Jacobian here is central differences of the DH FK
    from vsplan.arm_servo import ArmDrive

    sc = load_scenario(PANDA_FILE)
    drive = ArmDrive(sc)
    he = _homogeneous(sc.robot.hand_eye.R, sc.robot.hand_eye.t)
    q, h = drive.q.copy(), 1e-6
    C = panda_dh(q) @ he
    J = np.zeros((6, 7))
    for i in range(7):
        e = np.zeros(7)
        e[i] = h
        dC = (panda_dh(q + e) @ he - panda_dh(q - e) @ he) / (2 * h)
        W = C[:3, :3].T @ dC[:3, :3]
        J[:, i] = np.concatenate([C[:3, :3].T @ dC[:3, 3], [W[2, 1], W[0, 2], W[1, 0]]])
    twist = np.array([0.01, -0.02, 0.005, 0.05, -0.03, 0.1])  # m/s, rad/s (scene in metres)
    plain, _, _ = drive.rates(twist, 0.02, 0.0)
    q_ref = q + np.array([0.2, -0.1, 0.3, 0.1, -0.2, 0.1, 0.2])
    tracked, _, _ = drive.rates(twist, 0.02, 0.0, (q_ref, np.zeros(7)), 1.0)
    extra = tracked - plain
    assert np.linalg.norm(extra) > 1e-3  # it does something
    assert np.max(np.abs(J @ extra)) < 1e-8  # ... in the null space: the same camera twist
    assert np.max(np.abs(J @ plain - twist)) < 1e-8  # and the plain rates realise the twist
    assert extra @ (q_ref - q) > 0  # towards the planned joints
