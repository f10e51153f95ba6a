"""Scenario files: shipped scenes, defaults, round trips, schema, and the geometric checks.

Oracles independent of vsplan.scenario: scipy's rotation vectors for the paper's poses, the
pixel extremes of tests/oracles.py (limb circle) and plain perspective division for the image
margins, plain-numpy cone angles and distances, jsonschema for the JSON Schema, and yaml.safe_load
for reading files without vsplan's loader.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import re
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from oracles import project_point_pixel, sphere_pixel_extremes
from vsplan.scenario import (
    SCENARIO_SPEC, ControlConfig, EstimationConfig, Noise, PlannerConfig, Scenario, ScenarioError,
    BoxObstacle, SphereObstacle,
    dump_scenario, end_pose_margins, json_schema, load_scenario, reference_markdown,
    scenario_from_dict, scenario_to_dict, starter_yaml, validate_scenario,
)


ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.yaml"))
PAPER_41 = ROOT / "scenarios" / "paper_sphere_points_obstacle.yaml"
PAPER_42 = ROOT / "scenarios" / "paper_three_spheres.yaml"


def raw(path) -> dict:
    """A scenario file read by plain PyYAML (not vsplan's loader)."""
    with open(path, encoding="utf-8") as f:
        return yaml.safe_load(f)


def rot(rotvec) -> np.ndarray:
    return Rotation.from_rotvec(rotvec).as_matrix()


def assert_same_scenario(a: Scenario, b: Scenario, tol: float = 1e-12) -> None:
    """Every field equal; arrays to tol (rotations go through rotvec on the way)."""
    assert (a.name, a.description, a.units, a.seed) == (b.name, b.description, b.units, b.seed)
    for key in ("K", "K_estimated"):
        np.testing.assert_array_equal(getattr(a.camera, key), getattr(b.camera, key))
    assert (a.camera.width, a.camera.height, a.camera.noise) == (
        b.camera.width, b.camera.height, b.camera.noise)
    for p, q in ((a.initial, b.initial), (a.desired, b.desired)):
        np.testing.assert_allclose(p.R, q.R, atol=tol, rtol=0)
        np.testing.assert_array_equal(p.t, q.t)
    assert len(a.target.spheres) == len(b.target.spheres)
    assert len(a.target.points) == len(b.target.points)
    np.testing.assert_array_equal(a.target.centers, b.target.centers)
    np.testing.assert_array_equal(a.target.radii, b.target.radii)
    assert [o.kind for o in a.obstacles] == [o.kind for o in b.obstacles]
    for o, p in zip(a.obstacles, b.obstacles):
        np.testing.assert_array_equal(o.center, p.center)
        if o.kind == "box":
            np.testing.assert_array_equal(o.size, p.size)
            np.testing.assert_allclose(o.R, p.R, atol=tol, rtol=0)
        else:
            assert o.radius == p.radius
    assert (a.planner, a.estimation, a.control) == (b.planner, b.estimation, b.control)


# --- shipped scenes ------------------------------------------------------------------------------

def test_at_least_six_scenes_shipped():
    names = {p.name for p in SCENARIOS}
    assert {"paper_sphere_points_obstacle.yaml", "paper_three_spheres.yaml"} <= names
    assert len(SCENARIOS) >= 6


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_shipped_scene_validates_and_has_a_description(path):
    s = load_scenario(path)
    assert len(s.description) > 40
    assert s.source == str(path)
    assert (s.camera.width, s.camera.height) == (800, 600)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_json_schema_accepts_shipped_scene(path):
    schema = json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(raw(path), schema, cls=jsonschema.Draft202012Validator)


def _camera_frame(pose_R, pose_t, P):
    return (np.atleast_2d(P) - pose_t) @ pose_R  # R^T (P - t), row-wise


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_shipped_targets_inside_image_with_margin_oracle(path, record_error):
    """Oracle pixel extremes (limb circle / perspective division) at both ends with both K:
    every entity at least planner.margins.image_px inside, and the validator's fov margins
    equal the oracle's."""
    d = raw(path)
    s = load_scenario(path)
    W, H = d["camera"]["image_size"]
    margin = s.planner.margins.image_px
    margins = {(m.pose, m.path, m.value) for m in end_pose_margins(s) if m.kind == "fov"}
    for which in ("initial", "desired"):
        pose = d["poses"][which]
        R = rot(pose["rotvec"]) if "rotvec" in pose else np.array(pose["R"])
        t = np.array(pose["t"], float)
        for key in ("K", "K_estimated"):
            K = np.array(d["camera"].get(key, d["camera"]["K"]), float)
            worst = {}
            spheres = d["target"].get("spheres", [])
            if spheres:
                C = _camera_frame(R, t, [s_["center"] for s_ in spheres])
                ext = sphere_pixel_extremes(K, C, [s_["radius"] for s_ in spheres])
                for i, (u0, u1, v0, v1) in enumerate(ext):
                    worst[f"target.spheres[{i}]"] = min(u0, W - u1, v0, H - v1)
            for j, P in enumerate(d["target"].get("points", [])):
                Pc = _camera_frame(R, t, P)[0]
                assert Pc[2] > 0
                u, v = project_point_pixel(K, Pc)
                worst[f"target.points[{j}]"] = min(u, W - u, v, H - v)
            for name, value in worst.items():
                assert value >= margin, (which, key, name, value)
                mine = [m for (p, n, m) in margins if p == which and n == name]
                err = min(abs(m - value) for m in mine)
                record_error("scenario fov margin vs oracle extremes (px)", err)
                assert err < 1e-6


def test_paper_scenes_are_design_section_6():
    """The numbers of docs/design.md §6, with poses from scipy's rotation vectors."""
    a = load_scenario(PAPER_41)
    np.testing.assert_allclose(a.initial.R, rot([np.pi / 12, np.pi / 4, -np.pi / 6]), atol=1e-15)
    np.testing.assert_array_equal(a.initial.t, [-35, 10, 10])
    np.testing.assert_allclose(a.desired.R, np.eye(3), atol=0)
    np.testing.assert_array_equal(a.desired.t, [0, 0, 0])
    np.testing.assert_array_equal(a.camera.K_estimated, [[508, 0, 403], [0, 496, 302], [0, 0, 1]])
    np.testing.assert_array_equal(a.camera.K, [[500, 0, 400], [0, 500, 300], [0, 0, 1]])
    np.testing.assert_array_equal(a.target.centers, [[0, 0, 20], [6, 4, 20], [-5, -6, 22]])
    np.testing.assert_array_equal(a.target.radii, [3, 0, 0])
    (box,) = a.obstacles
    assert box.kind == "box"
    np.testing.assert_array_equal(box.center, [-16, 4, 2])
    np.testing.assert_array_equal(box.size, [10, 12, 14])
    np.testing.assert_array_equal(box.R, np.eye(3))
    assert a.planner.margins.clearance == 2
    assert (a.camera.noise.std_px, a.camera.noise.clip_px) == (0.5, 1.0)

    b = load_scenario(PAPER_42)
    np.testing.assert_allclose(b.initial.R, rot([0, np.pi / 3, -np.pi / 6]), atol=1e-15)
    np.testing.assert_array_equal(b.initial.t, [-20, 7, 18])
    np.testing.assert_array_equal(b.target.centers, [[-10, 2, 20], [-6, 3, 25], [5, 5, 20]])
    np.testing.assert_array_equal(b.target.radii, [2, 2, 2])
    np.testing.assert_array_equal(b.camera.K_estimated, [[410, 0, 405], [0, 380, 305], [0, 0, 1]])
    np.testing.assert_array_equal(b.camera.K, [[400, 0, 400], [0, 400, 300], [0, 0, 1]])
    assert b.obstacles == () and b.units == a.units == "mm"


def test_own_scenes_cover_the_brief():
    s = {p.stem: load_scenario(p) for p in SCENARIOS}
    mixed = s["two_spheres_three_points"].target
    assert (len(mixed.spheres), len(mixed.points)) == (2, 3)
    assert len(s["six_spheres"].target.spheres) >= 5
    kinds = [o.kind for o in s["obstacle_course"].obstacles]
    assert kinds.count("box") >= 2 and kinds.count("sphere") >= 1
    rotated = [o for o in s["obstacle_course"].obstacles if o.kind == "box" and
               not np.allclose(o.R, np.eye(3))]
    assert rotated


def test_infeasible_ring_has_no_feasible_crossing():
    """Independent argument for infeasible_ring.yaml (numpy only): the end camera centres lie on
    opposite sides of the plane of the coplanar sphere centres, and from every camera centre in
    that plane either the centres surround the camera (not all in front) or two viewing cones
    overlap by more than the occlusion margin allows."""
    d = raw(ROOT / "scenarios" / "infeasible_ring.yaml")
    C = np.array([s["center"] for s in d["target"]["spheres"]], float)
    r = np.array([s["radius"] for s in d["target"]["spheres"]], float)
    centroid = C.mean(axis=0)
    normal = np.linalg.svd(C - centroid)[2][2]
    assert np.max(np.abs((C - centroid) @ normal)) < 1e-12  # coplanar
    side = [np.dot(np.array(d["poses"][w]["t"], float) - centroid, normal) for w in ("initial", "desired")]
    assert side[0] * side[1] < 0
    e1 = C[0] - centroid
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    gamma = np.radians(d.get("planner", {}).get("margins", {}).get("occlusion_deg", 0.5))
    radii = np.concatenate([np.linspace(0.0, 40.0, 161), np.geomspace(40.0, 1e4, 60)])
    angles = np.radians(np.arange(0.0, 360.0, 1.0))
    clearance = 2.0
    worst = -np.inf
    for R in radii:
        for a in angles:
            p = centroid + R * (np.cos(a) * e1 + np.sin(a) * e2)
            v = C - p
            dist = np.linalg.norm(v, axis=1)
            if np.any(dist <= r + clearance):
                continue  # collision: infeasible anyway
            th = np.sort(np.arctan2(v @ e2, v @ e1))
            if np.max(np.diff(np.r_[th, th[0] + 2 * np.pi])) < np.pi:
                continue  # surrounded: no half-space (let alone a field of view) holds them all
            u = v / dist[:, None]
            sep = np.arccos(np.clip(u @ u.T, -1, 1)) - np.arcsin(r / dist)[:, None] - np.arcsin(r / dist)[None, :]
            np.fill_diagonal(sep, np.inf)
            worst = max(worst, sep.min())
    assert worst < gamma and worst < 0  # some pair always overlaps in the image


# --- defaults, loader details, API ----------------------------------------------------------------

MINIMAL = """\
camera:
  image_size: [800, 600]
  K: [[400, 0, 400], [0, 400, 300], [0, 0, 1]]
poses:
  initial: {rotvec: [0, 0.3, 0], t: [-8, 0, 2]}
  desired: {R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], t: [0, 0, 0]}
target:
  spheres: [{center: [-4, 0, 20], radius: 1.5}, {center: [4, 2, 22], radius: 1.5}, {center: [0, -4, 24], radius: 2}]
"""


def test_minimal_file_gets_the_dataclass_defaults(tmp_path):
    f = tmp_path / "tiny-scene.yaml"
    f.write_text(MINIMAL)
    s = load_scenario(f)
    assert s.name == "tiny-scene"  # the file name without extension
    np.testing.assert_array_equal(s.camera.K_estimated, s.camera.K)
    assert s.camera.noise == Noise()
    assert (s.planner, s.estimation, s.control) == (PlannerConfig(), EstimationConfig(), ControlConfig())
    assert (s.obstacles, s.target.points, s.description) == ((), (), "")
    fields = {f.name: f.default for f in dataclasses.fields(Scenario) if f.default is not dataclasses.MISSING}
    assert (s.units, s.seed) == (fields["units"], fields["seed"])


def test_schema_covers_every_dataclass_field():
    props = json_schema()["properties"]
    for section, cls in (("planner", PlannerConfig), ("estimation", EstimationConfig),
                         ("control", ControlConfig)):
        sch = props[section]["properties"]
        for f in dataclasses.fields(cls):
            key = f.metadata.get("key")
            if key:
                assert key[1] in sch[key[0]]["properties"], f.name
                assert sch[key[0]]["properties"][key[1]]["default"] == f.default
            elif dataclasses.is_dataclass(f.default):
                for g in dataclasses.fields(f.default):
                    assert sch[f.name]["properties"][g.name]["default"] == g.default
            else:
                assert sch[f.name]["default"] == f.default, f.name
    noise = props["camera"]["properties"]["noise"]["properties"]
    assert set(noise) == {f.name for f in dataclasses.fields(Noise)}


def test_docs_table_is_current():
    doc = (ROOT / "docs" / "scenario.md").read_text(encoding="utf-8")
    assert reference_markdown() in doc, "run: python scripts/update_scenario_docs.py"


def test_exponent_without_dot_is_a_number(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(MINIMAL + "estimation: {tol_px: 1e-9, damping: 2E-4}\n")
    s = load_scenario(f)
    assert s.estimation.tol_px == 1e-9 and s.estimation.damping == 2e-4


def test_error_carries_path_and_line(tmp_path):
    text = MINIMAL.replace("radius: 2}", "radius: -2}")
    f = tmp_path / "s.yaml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    e = info.value
    assert isinstance(e, ValueError)
    assert e.path == "target.spheres[2].radius" and e.line == 8 and e.source == str(f)
    assert str(e) == "target.spheres[2].radius: must be > 0, got -2 (line 8)"


def test_geometric_error_points_at_the_entity_line(tmp_path):
    text = MINIMAL.replace("{center: [0, -4, 24], radius: 2}", "{center: [0, -40, 24], radius: 2}")
    f = tmp_path / "s.yaml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match=r"^target\.spheres\[2\]: .* px outside the top border") as info:
        load_scenario(f)
    assert info.value.line == 8


def test_duplicate_key_is_reported(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(MINIMAL.replace("  image_size: [800, 600]\n", "  image_size: [800, 600]\n  image_size: [640, 480]\n"))
    with pytest.raises(ScenarioError, match=r"camera\.image_size: duplicate key \(first given at line 2\) \(line 3\)"):
        load_scenario(f)


def test_scenario_from_plain_dict_and_validate_in_code():
    data = yaml.safe_load(MINIMAL)
    s = scenario_from_dict(data, source="memory")
    assert s.name == "memory" and validate_scenario(s) is s
    bad = dataclasses.replace(s, obstacles=(SphereObstacle(np.array([30.0, 30, 30]), -1.0),))
    with pytest.raises(ScenarioError, match=r"^obstacles\[0\]\.sphere\.radius: must be > 0, got -1"):
        validate_scenario(bad)
    K = s.camera.K.copy()
    K[1, 0] = 3.0
    with pytest.raises(ScenarioError, match=r"^camera\.K: .*upper-triangular"):
        validate_scenario(dataclasses.replace(s, camera=dataclasses.replace(s.camera, K=K)))
    box = BoxObstacle(np.array([30.0, 30, 30]), np.ones(3), 2 * np.eye(3))
    with pytest.raises(ScenarioError, match=r"^obstacles\[0\]\.box\.R: expected a rotation matrix"):
        validate_scenario(dataclasses.replace(s, obstacles=(box,)))


def test_image_margin_in_the_message_is_the_oracle_value():
    """A point placed 12.5 px left of the image (plain perspective division) is reported so."""
    data = yaml.safe_load(MINIMAL)
    K = np.array(data["camera"]["K"], float)
    z = 21.0
    x = (-12.5 - K[0, 2]) / K[0, 0] * z
    data["target"]["points"] = [[x, 1.0, z]]
    data["poses"]["initial"], data["poses"]["desired"] = data["poses"]["desired"], data["poses"]["initial"]
    assert np.isclose(project_point_pixel(K, [x, 1.0, z])[0], -12.5)
    with pytest.raises(ScenarioError, match=r"^target\.points\[0\]: 12\.5 px outside the left border "
                       r"of the image at the initial pose with camera\.K$"):
        scenario_from_dict(data)


def test_rotation_of_pi_about_the_optical_axis_between_poses_is_accepted():
    """The path is parametrized about a pivot rotation (vsplan.path), so 180 deg is valid."""
    data = yaml.safe_load(MINIMAL)
    data["poses"]["initial"] = {"rotvec": [0.0, 0.0, np.pi], "t": [0, 0, 0]}
    s = scenario_from_dict(data)
    assert np.allclose(s.initial.R @ s.desired.R.T, np.diag([-1.0, -1.0, 1.0]), atol=1e-12)


def test_clearance_distance_is_exact():
    """Camera 1.5 in front of a box face (by construction) with clearance 2: refused with
    end_margins strict; accepted by default (the planner ramps the requirement from the end
    pose's own margin); a camera inside the box is refused either way (a hard limit)."""
    data = yaml.safe_load(MINIMAL)
    data["obstacles"] = [{"box": {"center": [0, 0, -3.5], "size": [4, 4, 4]}}]  # face at z = -1.5
    data["planner"] = {"end_margins": "strict"}
    with pytest.raises(ScenarioError, match=r"^poses\.desired\.t: camera centre is 1\.5 from obstacles\[0\] \(box\), "
                       r"less than planner\.margins\.clearance = 2$"):
        scenario_from_dict(data)
    data["planner"] = {}
    assert scenario_from_dict(data).planner.end_margins == "ramp"
    data["obstacles"] = [{"box": {"center": [0, 0, -1.5], "size": [4, 4, 4]}}]  # face at z = 0.5
    with pytest.raises(ScenarioError, match=r"^poses\.desired\.t: camera centre is inside obstacles\[0\] \(box\), "
                       r"0\.5 from its surface$"):
        scenario_from_dict(data)


def test_occlusion_margin_matches_plain_cone_angles():
    s = load_scenario(PAPER_42)
    for m in end_pose_margins(s):
        if m.kind != "occlusion":
            continue
        pose = s.initial if m.pose == "initial" else s.desired
        C = _camera_frame(pose.R, pose.t, s.target.centers)
        j = int(re.search(r"\[(\d+)\]", m.path).group(1))
        best = np.inf
        for i in range(j):
            a = np.arccos(np.dot(C[i], C[j]) / np.linalg.norm(C[i]) / np.linalg.norm(C[j]))
            gap = a - np.arcsin(2 / np.linalg.norm(C[i])) - np.arcsin(2 / np.linalg.norm(C[j]))
            best = min(best, abs(np.degrees(gap) - m.value))
        assert best < 1e-9



def test_paper_point_occlusion_end_pose_is_refused_by_eq19():
    """With planner.point_occlusion: paper the planner holds eq (19), (|o|^2 - o.H) / |o|^2 >= 0
    for sphere centre o and point H in the camera frame, at every w including the ends (a hard
    limit, docs/math.md §3). §4.1's start fails it for point[0], so validation refuses the
    file, quoting the value of the formula written out here; with the cone test it validates."""
    d = raw(PAPER_41)
    load_scenario(PAPER_41)
    d["planner"] = {**(d.get("planner") or {}), "point_occlusion": "paper"}
    p = d["poses"]["initial"]
    C = _camera_frame(rot(p["rotvec"]), np.array(p["t"], float),
                      [d["target"]["spheres"][0]["center"], *d["target"]["points"]])
    o, H = C[0], C[1]
    form = (o @ o - o @ H) / (o @ o)
    assert form < 0
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(d)
    assert exc.value.path == "target.points[0]"
    got = float(re.search(r"\(([-\d.e]+) < 0\)", exc.value.problem).group(1))
    assert "eq (19) against target.spheres[0] at the initial pose" in exc.value.problem
    assert got == pytest.approx(form, rel=1e-3)

# --- round trips ----------------------------------------------------------------------------------

@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_load_dump_load_round_trip(path, tmp_path):
    a = load_scenario(path)
    out = tmp_path / "copy.yaml"
    dump_scenario(a, out)
    b = load_scenario(out)
    assert_same_scenario(a, b)
    jsonschema.validate(raw(out), json_schema(), cls=jsonschema.Draft202012Validator)
    dump_scenario(b, tmp_path / "again.yaml")  # a second round drifts by at most an ulp
    assert_same_scenario(a, load_scenario(tmp_path / "again.yaml"))
    assert sorted(os.listdir(tmp_path)) == ["again.yaml", "copy.yaml"]  # no temp files left


def test_sqpmethod_with_box_is_rejected():
    data = yaml.safe_load(MINIMAL)
    data["planner"] = {"solver": "sqpmethod"}
    data["obstacles"] = [{"box": {"center": [30, 30, 30], "size": [1, 2, 3]}}]
    with pytest.raises(ScenarioError, match=r"planner\.solver: sqpmethod cannot plan scenes with box"):
        scenario_from_dict(data)


def test_round_trip_of_unusual_values(tmp_path):
    data = yaml.safe_load(MINIMAL)
    data["description"] = 'quotes " and \' colons: # hash\nnewline, degrees °, tab\t, backslash \\'
    data["name"] = "yes"  # a YAML 1.1 boolean when unquoted
    data["units"] = "m"
    # (sqpmethod with a box is rejected: see test_sqpmethod_with_box_is_rejected)
    data["planner"] = {"objective": "none", "degree": {"rotation": 2, "translation": 3},
                       "margins": {"image_px": 7.25, "visibility": 0.125}, "visibility": False}
    data["estimation"] = {"tol_px": 1e-9, "damping": 0.0}
    data["control"] = {"feedforward": False, "interaction": "planned", "dt": 1 / 3}
    data["obstacles"] = [{"box": {"center": [30, 30, 30], "size": [1, 2, 3],
                                  "R": rot([0.1, -0.2, 0.3]).tolist()}},
                         {"sphere": {"center": [-30, 30, 30], "radius": 0.1}}]
    a = scenario_from_dict(data, source="x.yaml")
    for comments in (True, False):
        out = tmp_path / f"c{comments}.yaml"
        dump_scenario(a, out, comments=comments)
        b = load_scenario(out)
        assert_same_scenario(a, b)
    assert b.name == "yes" and b.control.dt == 1 / 3


def test_dict_round_trip_and_starter():
    s = load_scenario(PAPER_41)
    assert_same_scenario(s, scenario_from_dict(copy.deepcopy(scenario_to_dict(s)), source=s.source))
    assert_same_scenario(s, scenario_from_dict(scenario_to_dict(s, rotations="R"), source=s.source))
    from vsplan.spec import load_yaml
    text = starter_yaml("my-scene")
    st = scenario_from_dict(load_yaml(text))
    assert st.name == "my-scene" and len(st.obstacles) == 1
    jsonschema.validate(yaml.safe_load(text), json_schema(), cls=jsonschema.Draft202012Validator)
    assert all(line.startswith("#") or "  # " in line or line.lstrip().startswith("- ")
               for line in text.splitlines()), "every key is commented"


def test_dump_is_atomic(tmp_path, monkeypatch):
    s = load_scenario(PAPER_42)
    out = tmp_path / "s.yaml"
    out.write_text("old content\n")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        dump_scenario(s, out)
    assert out.read_text() == "old content\n"
    assert os.listdir(tmp_path) == ["s.yaml"]


def test_spec_top_level_keys_match_design_section_4():
    assert list(SCENARIO_SPEC.fields) == ["name", "description", "units", "seed", "camera", "poses",
                                          "images",
                                          "target", "obstacles", "planner", "estimation", "control",
                                          "robot"]
    assert json.loads(json.dumps(json_schema()))["$schema"].endswith("2020-12/schema")
