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
