"""The robot in a scenario (vsplan.arm, the `robot:` section): field-named validation, units, and
the joint-space verdict on the free-camera plan, checked against the UR5's DH table and its
closed-form shoulder-pan angle (tests/robot_oracle.py), not against vsplan's kinematics."""

import copy
from pathlib import Path

import numpy as np
import pytest

from robot_oracle import panda_dh, panda_frames, ur5_dh, ur5_shoulder_pan
from robot_scenes import ur5_q1_data
from vsplan import arm
from vsplan.cli import main
from vsplan.geometry import Pose, compose, invert, matrix_from_rotvec
from vsplan.planner import plan_scenario
from vsplan.scenario import ScenarioError, load_scenario, scenario_from_dict
from vsplan.spec import load_yaml

ROOT = Path(__file__).resolve().parents[1]
UR5_FILE = ROOT / "scenarios" / "ur5_three_spheres.yaml"
PANDA_FILE = ROOT / "scenarios" / "panda_sphere_points.yaml"


@pytest.fixture(scope="module")
def ur5_data():
    return load_yaml(UR5_FILE.read_text())


@pytest.fixture(scope="module")
def ur5_scene():
    return load_scenario(UR5_FILE)


@pytest.fixture(scope="module")
def ur5_q1_scene():
    return scenario_from_dict(ur5_q1_data())


def _with(data, path, value):
    d = copy.deepcopy(dict(data))
    node = d
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return d


def _error(data) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    return info.value


def test_initial_pose_is_fk_of_q_initial_times_hand_eye_in_mm(ur5_data, ur5_scene):
    r = ur5_data["robot"]
    H = ur5_dh(np.array(r["q_initial"]))
    H[:3, 3] *= 1000.0  # the DH table is in metres, the scene in mm
    he = np.eye(4)
    he[:3, :3], he[:3, 3] = matrix_from_rotvec(r["hand_eye"]["rotvec"]), r["hand_eye"]["t"]
    base = np.eye(4)
    base[:3, :3], base[:3, 3] = matrix_from_rotvec(r["base"]["rotvec"]), r["base"]["t"]
    expect = base @ H @ he
    assert np.abs(ur5_scene.initial.t - expect[:3, 3]).max() < 1e-9
    assert np.abs(ur5_scene.initial.R - expect[:3, :3]).max() < 1e-12


def test_initial_pose_is_derived_when_omitted_and_required_without_robot(ur5_data, ur5_scene):
    d = copy.deepcopy(dict(ur5_data))
    del d["poses"]["initial"]
    assert np.abs(scenario_from_dict(d).initial.t - ur5_scene.initial.t).max() < 1e-9
    del d["robot"]
    err = _error(d)
    assert err.path == "poses.initial" and "only with a robot" in err.problem


def test_a_scene_in_metres_is_the_same_scene(ur5_data, ur5_scene):
    d = copy.deepcopy(dict(ur5_data))
    d["units"] = "m"
    for which in ("initial", "desired"):
        d["poses"][which]["t"] = [v / 1000 for v in d["poses"][which]["t"]]
    d["target"]["spheres"] = [{"center": [v / 1000 for v in s["center"]],
                               "radius": s["radius"] / 1000} for s in d["target"]["spheres"]]
    d["planner"]["margins"]["clearance"] = d["planner"]["margins"]["clearance"] / 1000
    d["robot"]["hand_eye"]["t"] = [v / 1000 for v in d["robot"]["hand_eye"]["t"]]
    s_m = scenario_from_dict(d)
    assert np.abs(1000 * s_m.initial.t - ur5_scene.initial.t).max() < 1e-9
    # the mm numbers read as metres: F° no longer matches the arm, F* is out of its reach
    wrong = _with(ur5_data, ("units",), "m")
    assert _error(wrong).path == "poses.initial"
    del wrong["poses"]["initial"]
    assert "out of the ur5's reach" in _error(wrong).problem


@pytest.mark.parametrize("path, value, field, words", [
    (("robot", "q_initial"), [0.1] * 5, "robot.q_initial", "has 5 values, the ur5 has 6 joints"),
    (("robot", "q_initial"), [0, -1.7, 3.12, -1.57, -1.57, 0], "robot.q_initial[2]",
     "outside joint q3 (elbow_joint) limits"),
    (("robot", "joint_margin"), 3.2, "robot.joint_margin", "leaves no room in joint q3"),
    (("robot", "model"), "no_such_arm.urdf", "robot.model", "cannot read the URDF"),
    (("robot", "tool"), "flange", "robot.tool", "no link 'flange'"),
    (("units",), "inch", "units", "with a robot must be m, cm or mm"),
    (("poses", "initial"), {"rotvec": [0, 0, 0], "t": [0, 0, 0]}, "poses.initial",
     "differs from base·FK(robot.q_initial)·hand_eye"),
])
def test_field_named_errors(ur5_data, path, value, field, words):
    err = _error(_with(ur5_data, path, value))
    assert err.path == field and words in err.problem, str(err)


def test_out_of_reach_desired_pose_exits_2_with_the_distance(ur5_data, tmp_path, capsys):
    # 2 m from the base, 0.6 m from the floor: the UR5 (about 0.85 m + tool) cannot get there
    d = _with(ur5_data, ("poses", "desired", "t"), [2000.0, 0.0, 600.0])
    err = _error(d)
    assert err.path == "poses.desired" and "out of the ur5's reach" in err.problem
    off = float(err.problem.split("closest camera pose is ")[1].split(" ")[0])
    # no arm pose is nearer than |F* - shoulder| - (the sum of the URDF's link offsets from the
    # shoulder to tool0, + the camera's 50 mm): the triangle inequality
    shoulder = np.array([0, 0, 89.159])
    longest = 135.85 + np.hypot(119.7, 425) + 392.25 + 93 + 94.65 + 82.3 + 50
    assert np.linalg.norm(np.array([2000.0, 0, 600]) - shoulder) - longest - 1 < off < 2000
    bad = tmp_path / "far.yaml"
    import yaml

    bad.write_text(yaml.safe_dump(_plain(d)))
    assert main(["validate", str(bad)]) == 2
    err_text = capsys.readouterr().err
    assert len(err_text.splitlines()) == 1 and "poses.desired: out of the ur5's reach" in err_text


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_plain(v) for v in x]
    return x


def test_free_camera_plan_crosses_the_shoulder_pan_limit(ur5_q1_scene):
    ur5_scene = ur5_q1_scene
    plan = plan_scenario(ur5_scene)
    assert plan.success
    v = arm.check_plan(ur5_scene, plan, samples=251)
    first = v["first_violation"]
    assert not v["satisfied"] and first["constraint"] == "joint q1 upper"
    assert first["message"].startswith("joint q1 (shoulder_pan_joint) upper: -")
    # Independent: the closed-form q1 of the UR5 along the planned camera path, on the branch
    # of q_initial and unwrapped from it, crosses the limit less margin where the verdict says.
    spec = ur5_scene.robot
    upper = 2 * np.pi - spec.joint_margin
    w = np.linspace(0, 1, 251)
    q1, prev = [], spec.q_initial[0]
    for x in w:
        cam = compose(ur5_scene.initial, plan.pose(x))
        F = compose(compose(invert(spec.base), cam), invert(spec.hand_eye))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = F.R, F.t / 1000.0
        cands = [c + 2 * np.pi * k for c in ur5_shoulder_pan(T) for k in range(-2, 3)]
        prev = min(cands, key=lambda c: abs(c - prev))
        q1.append(prev)
    q1 = np.array(q1)
    crossed = w[np.argmax(q1 > upper)]
    assert q1.max() > upper + 0.1
    assert abs(first["w_first"] - crossed) <= 1 / 250 + 1e-12
    assert abs(v["margins"]["joint q1 upper"]["min_margin"] - (upper - q1.max())) < 1e-6


def test_solve_reports_the_verdict_and_keeps_the_plan_status(ur5_q1_scene):
    from vsplan.pipeline import solve

    res = solve(ur5_q1_scene, progress=None, stop_after="plan")  # robot.planning: camera
    d = res.to_dict()
    assert d["plan"]["success"] and d["status"] == "success"
    assert d["robot"]["first_violation"]["constraint"] == "joint q1 upper"
    assert "joint_path" not in d["plan"] and "plan_used" not in d["robot"]


def test_reachable_desired_pose_is_found_inside_the_limits(ur5_scene):
    spec, robot = ur5_scene.robot, arm.kinematics(ur5_scene.robot)
    res = arm.reach(spec, robot, ur5_scene.desired)
    lo, hi = arm.limits(spec, robot)
    assert res.converged and np.all(res.q >= lo) and np.all(res.q <= hi)
    H = ur5_dh(res.q)  # independent FK of the IK solution
    cam = compose(compose(spec.base, Pose(H[:3, :3], 1000 * H[:3, 3])), spec.hand_eye)
    assert np.linalg.norm(cam.t - ur5_scene.desired.t) < 1e-5  # mm


def test_validation_keeps_the_joints_at_f_star_and_the_planner_ends_there():
    # q_desired (validation's reach check) puts the camera at F* by the independent DH model,
    # inside the URDF limits less the margin; the joint plan's end q* (its first IK seed, the
    # free plan being lost by the arm) is the same configuration.
    from robot_oracle import urdf_limits
    from vsplan.planner import problem_from_scenario

    scene = load_scenario(PANDA_FILE)
    spec = scene.robot
    q = np.asarray(spec.q_desired)
    H = panda_dh(q)
    cam = compose(compose(spec.base, Pose(H[:3, :3], H[:3, 3])), spec.hand_eye)
    assert np.abs(cam.t - scene.desired.t).max() < 1e-9
    assert np.abs(cam.R - scene.desired.R).max() < 1e-9
    lim = np.array(list(urdf_limits("panda").values()))[:, :2]
    assert np.all(q >= lim[:, 0] + spec.joint_margin) and np.all(q <= lim[:, 1] - spec.joint_margin)
    problem = problem_from_scenario(scene, scene.initial, scene.desired)
    ends = arm.joint_problem(scene, problem, plan_scenario(scene), ends=1).robot.q_ends
    assert np.abs(ends[0] - q).max() < 1e-9


def test_panda_free_camera_plan_leaves_every_joint_path_s_reach():
    scene = load_scenario(PANDA_FILE)
    spec = scene.robot
    # F° is base·FK(q_initial)·hand_eye with the DH table (the scene is in metres)
    H = panda_dh(spec.q_initial)
    assert np.abs(compose(compose(spec.base, Pose(H[:3, :3], H[:3, 3])), spec.hand_eye).t
                  - scene.initial.t).max() < 1e-12
    plan = plan_scenario(scene)
    assert plan.success
    v = arm.check_plan(scene, plan, samples=251)
    assert not v["satisfied"]
    # Independent: the distance from the shoulder (frame 2) to the wrist (frame 6) depends on
    # q4 alone; inside q4's limits (Franka: [-3.0718, -0.0698], less joint_margin) it is at
    # most d_max. The wrist lies on a circle of radius 0.088 about frame 7's origin (0.107
    # behind the flange, in the plane normal to the flange axis), so where even the nearest
    # point of that circle is farther than d_max no joint vector inside the limits reaches.
    q4 = np.linspace(-3.0718, -0.0698 - spec.joint_margin, 4001)
    shoulder = np.array([0, 0, 0.333])
    d_max = max(np.linalg.norm(panda_frames([0, 0, 0, x, 0, 0, 0])[5][:3, 3] - shoulder)
                for x in q4)
    w = np.linspace(0, 1, 251)
    d_min = []
    for x in w:
        F = compose(compose(invert(spec.base), compose(scene.initial, plan.pose(x))),
                    invert(spec.hand_eye))
        z = F.R[:, 2]
        c = F.t - 0.107 * z - shoulder
        along = c @ z
        d_min.append(np.hypot(max(np.linalg.norm(c - along * z) - 0.088, 0.0), along))
    d_min = np.array(d_min)
    assert d_min[0] < d_max and d_min[-1] < d_max
    proven = w[np.argmax(d_min > d_max)]
    assert d_min.max() > d_max + 0.01 and 0 < proven < 1
    assert v["reachable_until_w"] <= proven and v["first_violation"]["w_first"] <= proven
