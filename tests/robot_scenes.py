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
