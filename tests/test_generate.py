"""vsplan.generate and `vsplan generate`: random scenes that validate, are reproducible, matter.

Validation is vsplan's own (load_scenario of the written file, for 100 seeds). The properties
the generator promises beyond validation are re-checked with oracles that share no code with
vsplan (tests/plan_oracle.py, tests/oracles.py): exact pixel extremes of the limb circles and
plain perspective for the field of view with both K, cone gaps for occlusion, SciPy rotations
for the initial rotation angle, a slab test / segment-ball distance for "the obstacle is across
the straight path between the camera centres", box-surface sampling for the camera clearance.
"""

from __future__ import annotations

import contextlib
import io
import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import plan_oracle as po
from visibility_oracle import segments_hit_box
from vsplan import generate as gen
from vsplan.cli import main
from vsplan.scenario import load_scenario

COUNTS = [(3, 0, 1), (1, 2, 1), (4, 1, 2), (0, 4, 0), (3, 2, 0)]


def _world_to_cam(R, t, P):
    return (np.atleast_2d(P) - t) @ R


def test_100_seeds_write_files_that_validate(tmp_path):
    kinds = set()
    for seed, counts in zip(range(100), itertools.cycle(COUNTS)):
        data = gen.generate_data(*counts, seed)
        path = tmp_path / f"s{seed}.yaml"
        gen.write_generated(data, path, comments=False)
        s = load_scenario(path)  # the file, not the generator's object, must validate
        assert (len(s.target.spheres), len(s.target.points), len(s.obstacles)) == counts
        kinds |= {ob.kind for ob in s.obstacles}
    assert kinds == {"box", "sphere"}


@pytest.mark.parametrize("seed", range(6))
def test_generated_scene_properties_by_oracles(seed):
    counts = COUNTS[seed % 3]
    s = gen.generate_scenario(*counts, seed=seed)
    m = s.planner.margins
    # Initial rotation 20-70 deg (SciPy), desired pose = world frame.
    angle = np.degrees(Rotation.from_matrix(s.initial.R).magnitude())
    assert 20 - 1e-6 <= angle <= 70 + 1e-6
    np.testing.assert_array_equal(s.desired.R, np.eye(3))
    C, r = s.target.centers, s.target.radii
    for pose in (s.initial, s.desired):
        cam = _world_to_cam(pose.R, pose.t, C)
        for K in (s.camera.K, s.camera.K_estimated):
            assert po.pose_is_clear(K, s.camera.width, s.camera.height, cam, r, m.image_px,
                                    m.occlusion_deg, m.clearance)
    # Every obstacle meets the straight segment between the camera centres (it matters), and
    # both camera centres keep the clearance.
    a, b = s.initial.t, s.desired.t
    for ob in s.obstacles:
        if ob.kind == "box":
            assert segments_hit_box(a, b, ob.center, ob.size, ob.R)[0] or \
                po.sampled_box_distance(a + np.linspace(0, 1, 201)[:, None] * (b - a),
                                        ob.center, ob.size, ob.R).min() < m.clearance
            d_ends = po.sampled_box_distance(np.array([a, b]), ob.center, ob.size, ob.R, 0.02)
        else:
            d_seg = po.segment_ball_distance(ob.center - a, b - a)
            assert d_seg < ob.radius + m.clearance
            d_ends = np.linalg.norm(np.array([a, b]) - ob.center, axis=1) - ob.radius
        assert d_ends.min() >= m.clearance


def test_same_seed_same_file_and_cli(tmp_path):
    files = []
    for name in ("a.yaml", "b.yaml", "c.yaml"):
        seed = "3" if name != "c.yaml" else "4"
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            code = main(["generate", "--spheres", "3", "--points", "1", "--obstacles", "2",
                         "--seed", seed, "-o", str(tmp_path / name)])
        assert code == 0 and "wrote" in out.getvalue()
        files.append((tmp_path / name).read_bytes())
    assert files[0] == files[1]
    assert files[0] != files[2]
    s = load_scenario(tmp_path / "a.yaml")
    assert s.summary() == "3 spheres, 1 point, 2 obstacles"
    # The Python API gives the scenario of the file.
    g = gen.generate_scenario(3, 1, 2, seed=3)
    np.testing.assert_array_equal(g.target.centers, s.target.centers)
    np.testing.assert_array_equal(g.initial.R, s.initial.R)


def test_impossible_requests_are_clear_errors(monkeypatch, capsys):
    with pytest.raises(ValueError, match=r"^n_spheres, n_points: .*2 sphere\(s\) and 0 point"):
        gen.generate_scenario(2, 0, 0, seed=0)
    with pytest.raises(ValueError, match=r"^n_obstacles: must be an integer >= 0, got -1"):
        gen.generate_scenario(3, 0, -1, seed=0)
    assert main(["generate", "--spheres", "1", "--points", "1", "-o", "-"]) == 2
    assert "vsplan generate: n_spheres, n_points" in capsys.readouterr().err
    # Every candidate rejected: bounded tries, then the most frequent reason.
    monkeypatch.setitem(gen.SLACK, "fov", 1e6)
    with pytest.raises(ValueError, match=r"could not generate a target .* in 5 tries \(most "
                       r"frequent rejection: .+\); ask for fewer entities"):
        gen.generate_scenario(3, 0, 0, seed=1, max_tries=5)
