"""Robot scenes the tests build from the shipped UR5 file (plain data, as loaded from YAML)."""

from pathlib import Path

from vsplan.spec import load_yaml

UR5_FILE = Path(__file__).resolve().parents[1] / "scenarios" / "ur5_three_spheres.yaml"


def ur5_q1_data() -> dict:
    """The UR5 scene with the shoulder pan wound up, q1 = 6.1 rad, F* 0.5 rad further round the
    base: the free-camera plan takes q1 past its upper limit. Planned as a free camera
    (robot.planning camera): its joint-aware plan needs long solves."""
    d = load_yaml(UR5_FILE.read_text())
    del d["poses"]["initial"]  # derived from q_initial
    d["poses"]["desired"] = {"rotvec": [-2.221248, 2.184183, -0.019783],
                             "t": [356.093, 231.726, 436.49]}
    d["target"]["spheres"] = [{"center": c, "radius": 20}
                              for c in ([362, 97, 100], [426, 163, 130], [423, 93, 70])]
    d["robot"]["q_initial"] = [6.1, -1.7, 1.7, -1.57, -1.57, 0.0]
    d["robot"]["planning"] = "camera"
    return d


def ur5_short_way_only_data() -> dict:
    """The UR5 scene with two points beside the spheres, 330 px left and right of the image
    centre at F° (depth 300 mm), and a ceiling box 40 mm above the camera (clearance 20 mm).
    The free-camera plan turns the image 29 deg the short way, past q6's upper limit (as in
    the shipped scene); the joint plan turns it -331 deg the other way round, rising at most
    ~19 mm under the ceiling (measured: success at N = 37 adaptive points in 3.5 s at load 4;
    an earlier docstring here said the ceiling forbids it: it does not)."""
    import numpy as np

    from vsplan.geometry import Pose

    d = load_yaml(UR5_FILE.read_text())
    p = d["poses"]["initial"]
    F0 = Pose.from_rotvec(p["rotvec"], p["t"])
    d["target"]["points"] = [(F0.R @ (300.0 * np.array([u / 400.0, 0, 1])) + F0.t).round(3).tolist()
                             for u in (-330.0, 330.0)]
    d["obstacles"] = [{"box": {"center": [380, 260, round(F0.t[2] + 45, 3)],
                               "size": [700, 700, 10]}}]
    d["planner"]["max_cpu_time"] = 60.0
    return d


def paper_three_spheres_panda_data() -> dict:
    """The paper's §4.2 scene (three spheres) with a Panda mounted so that F° is the arm at a
    nominal pose, the camera 50 mm along the flange's x: base = F°·(DH(q°)·hand_eye)⁻¹ (the
    published DH table, tests/robot_oracle.py). Its free-camera plan is a real solve that the
    arm can follow, the start of the joint plan (scripts/bench_joints.py's paper-4.2+panda)."""
    import numpy as np

    from robot_oracle import panda_dh
    from vsplan.geometry import Pose, compose, invert, rotvec_from_matrix

    d = load_yaml((UR5_FILE.parent / "paper_three_spheres.yaml").read_text())
    q = [0.0558272, 0.755322, 0.2545442, -1.308447, -0.1947326, 2.0397057, 2.4263311]
    scale = {"m": 1.0, "cm": 100.0, "mm": 1000.0}[d.get("units", "mm")]
    H = panda_dh(np.array(q))
    hand_eye = Pose(np.eye(3), np.array([0.05, 0.0, 0.0]) * scale)
    p = d["poses"].pop("initial")  # derived from q_initial
    base = compose(Pose.from_rotvec(p["rotvec"], p["t"]),
                   invert(compose(Pose(H[:3, :3], H[:3, 3] * scale), hand_eye)))
    d["robot"] = {"model": "panda", "q_initial": q,
                  "base": {"rotvec": rotvec_from_matrix(base.R).tolist(), "t": base.t.tolist()},
                  "hand_eye": {"rotvec": [0, 0, 0], "t": hand_eye.t.tolist()}}
    return d


def paper_sphere_points_ur5_data() -> dict:
    """The paper's §4.1 scene (a sphere, three points, a box) with a UR5 mounted so that F° is
    the arm at a nominal pose, the camera 50 mm along the flange's z: base = F°·(DH(q°)·
    hand_eye)⁻¹ (the published DH table). The joint plan has separating planes (the box) and
    one start, the followed free-camera plan (scripts/bench_joints.py's paper-4.1+ur5)."""
    import numpy as np

    from robot_oracle import ur5_dh
    from vsplan.geometry import Pose, compose, invert, rotvec_from_matrix

    d = load_yaml((UR5_FILE.parent / "paper_sphere_points_obstacle.yaml").read_text())
    q = [0.3, -1.7, 1.7, -1.57, -1.57, 0.0]
    H = ur5_dh(np.array(q))
    hand_eye = Pose(np.eye(3), np.array([0.0, 0.0, 50.0]))  # mm
    p = d["poses"].pop("initial")  # derived from q_initial
    base = compose(Pose.from_rotvec(p["rotvec"], p["t"]),
                   invert(compose(Pose(H[:3, :3], H[:3, 3] * 1000.0), hand_eye)))
    d["robot"] = {"model": "ur5", "q_initial": q,
                  "base": {"rotvec": rotvec_from_matrix(base.R).tolist(), "t": base.t.tolist()},
                  "hand_eye": {"rotvec": [0, 0, 0], "t": hand_eye.t.tolist()}}
    return d
