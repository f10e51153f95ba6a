"""The images path: scenario images -> detection -> correspondence -> estimate -> plan.

Test images are rendered here by the oracle alone (tests/oracles.py ray casting with
supersampling, flat colours, discs for points; camera-frame coordinates by plain R^T (P - t)),
never by vsplan's renderer, so the pipeline is checked against the true poses and the exact
projections, not against its own drawing.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image
from scipy.spatial.transform import Rotation

from oracles import project_point_pixel, raycast_sphere_mask
from vsplan import from_images, pipeline
from vsplan.cli import main
from vsplan.geometry import pose_error, relative
from vsplan.imaging import features_from_pixels, measure_exact
from vsplan.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
COLOURS = ["#e02010", "#1040e0", "#20c030", "#e0c010", "#c020c0", "#10c0c0"]


def _camera_frame(pose: dict, P) -> np.ndarray:
    R = Rotation.from_rotvec(pose["rotvec"]).as_matrix()
    return (np.asarray(P, float) - np.asarray(pose["t"], float)) @ R


def oracle_png(path, data: dict, which: str, s: int = 3, seed: int = 0, drop=(), extra=()):
    """Ray-cast image of a scenario dict at poses[which] (flat colours over grey, noise 2/255).

    drop: entity indices left out; extra: more (centre_cam, radius, '#rrggbb') balls.
    """
    W, H = data["camera"]["image_size"]
    K = np.array(data["camera"]["K"], float)
    pose = data["poses"][which]
    tgt = data["target"]
    img = np.full((H, W, 3), 0.45)
    items = []
    for i, sph in enumerate(tgt["spheres"]):
        items.append(("sphere", _camera_frame(pose, sph["center"]), sph["radius"],
                      sph.get("color", "#d85a1a"), 0))
    for p in tgt["points"]:
        pos = p["position"] if isinstance(p, dict) else p
        col = p.get("color", "#d85a1a") if isinstance(p, dict) else "#d85a1a"
        items.append(("point", _camera_frame(pose, pos), 0.0, col, 8.0))
    items = [it for k, it in enumerate(items) if k not in drop]
    items += [("sphere", np.asarray(c, float), r, col, 0) for c, r, col in extra]
    for kind, c, r, col, size in sorted(items, key=lambda it: -np.linalg.norm(it[1])):
        rgb = np.array([int(col[i:i + 2], 16) for i in (1, 3, 5)]) / 255.0
        if kind == "sphere":
            # one ray per pixel finds the box, then s x s rays per pixel inside it (+2 px)
            rows, cols = np.nonzero(raycast_sphere_mask(K, W, H, c, r, 1))
            if len(rows) == 0:
                continue
            r0, c0 = max(rows.min() - 2, 0), max(cols.min() - 2, 0)
            h, w = min(rows.max() + 3, H) - r0, min(cols.max() + 3, W) - c0
            Kc = K.copy()
            Kc[:2, 2] -= [c0, r0]  # the crop's pixel grid
            cover = raycast_sphere_mask(Kc, w, h, c, r, s).reshape(h, s, w, s).mean(axis=(1, 3))
        else:
            uv = project_point_pixel(K, c)
            r0, c0 = int(max(uv[1] - size, 0)), int(max(uv[0] - size, 0))
            h, w = int(min(uv[1] + size, H)) - r0, int(min(uv[0] + size, W)) - c0
            u = c0 + (np.arange(w * s) + 0.5) / s
            v = r0 + (np.arange(h * s) + 0.5) / s
            hit = (u[None, :] - uv[0]) ** 2 + (v[:, None] - uv[1]) ** 2 <= (size / 2) ** 2
            cover = hit.reshape(h, s, w, s).mean(axis=(1, 3))
        view = img[r0:r0 + h, c0:c0 + w]
        view += (rgb - view) * cover[..., None]
    img += np.random.default_rng(seed).normal(0, 2 / 255, img.shape)
    Image.fromarray(np.clip(np.round(img * 255), 0, 255).astype(np.uint8)).save(path)


def scene(name: str, colours: bool, exact: bool = False) -> dict:
    """A shipped scene as a dict; colours on every entity; exact: K_estimated = K, no noise."""
    d = yaml.safe_load((ROOT / "scenarios" / name).read_text())
    tgt = d["target"]
    n = len(tgt["spheres"])
    if colours:
        for i, sph in enumerate(tgt["spheres"]):
            sph["color"] = COLOURS[i]
        tgt["points"] = [{"position": p, "color": COLOURS[n + j]} for j, p in enumerate(tgt["points"])]
    if exact:
        d["camera"]["K_estimated"] = d["camera"]["K"]
        d["camera"]["noise"] = {"std_px": 0.0, "clip_px": 1.0}
    return d


def write_scene(tmp_path, d: dict, images=True, poses=True, **oracle) -> Path:
    """The scenario file (images next to it, rendered by the oracle) in tmp_path."""
    if images:
        for which in ("initial", "desired"):
            oracle_png(tmp_path / f"{which}.png", d, which, **oracle)
        d = {**d, "images": {"initial": "initial.png", "desired": "desired.png"}}
    if not poses:
        d = {k: v for k, v in d.items() if k != "poses"}
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def _assert_true_assignment(sc, views, tol_px=0.6):
    """Each entity's detected feature is at its exact image (true K, normalized with K_est)."""
    f = sc.camera.K_estimated[0, 0]
    truth = sc.initial, sc.desired
    for which, pose in zip(from_images.VIEWS, truth):
        exact = measure_exact(sc.target, sc.camera.K, sc.camera.K_estimated, pose)
        s = features_from_pixels(sc.target, sc.camera.K_estimated, views[which].pixels)
        assert np.abs(s - exact).max() * f < tol_px, which


def test_coloured_images_give_the_true_pose(tmp_path, record_error):
    """Oracle images, K_estimated = K, no feature noise: the estimate is the true F* in F°."""
    path = write_scene(tmp_path, scene("paper_sphere_points_obstacle.yaml", True, exact=True))
    sc = load_scenario(path)
    views = from_images.measure_images(sc)
    assert [v.matching for v in views.values()] == ["colour", "colour"]
    _assert_true_assignment(sc, views, tol_px=0.1)
    est = pipeline.estimate(sc, views=views)
    assert est.converged and est.measurement == "images"
    rot, trans = pose_error(relative(sc.initial, sc.desired), est.relative)
    record_error("images: F* in F° vs truth, exact K (deg)", rot)
    assert rot < 0.05 and trans < 0.01


@pytest.mark.parametrize("name, ambiguous", [("paper_three_spheres.yaml", ()),
                                             ("paper_sphere_points_obstacle.yaml", ("desired",))])
def test_paper_scenes_without_colours(tmp_path, name, ambiguous):
    """The fit finds the true assignment; §4.1's F* view is symmetric (a 180 deg turn about the
    sphere's line of sight nearly swaps the two points), which is reported as ambiguous."""
    path = write_scene(tmp_path, scene(name, colours=False))
    sc = load_scenario(path)
    views = from_images.measure_images(sc)
    assert {v.matching for v in views.values()} == {"permutations"}
    _assert_true_assignment(sc, views)
    assert tuple(w for w in from_images.VIEWS if views[w].ambiguity) == ambiguous
    for w in ambiguous:
        assert views[w].ambiguity.startswith(f"{tmp_path / (w + '.png')}: two assignments")
    est = pipeline.estimate(sc, views=views)
    assert est.converged == (not ambiguous)


def test_hungarian_assignment_per_restart(tmp_path, monkeypatch):
    """The path for many entities (forced here on §4.2): Hungarian assignment at each start."""
    path = write_scene(tmp_path, scene("paper_three_spheres.yaml", colours=False))
    sc = load_scenario(path)
    monkeypatch.setattr(from_images, "MAX_PERMUTED", 0)
    views = from_images.measure_images(sc)
    assert {v.matching for v in views.values()} == {"hungarian"}
    _assert_true_assignment(sc, views)


def test_solve_without_poses_plans_and_writes_the_plan(tmp_path, capsys):
    d = scene("paper_three_spheres.yaml", colours=True)
    path = write_scene(tmp_path, d, poses=False)
    # the images themselves come from the true poses: write them first, then drop the poses
    out = tmp_path / "out"
    code = main(["solve", str(path), "-o", str(out)])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "detect" in text and "no true poses" in text and "track" not in text.split("status")[0]
    res = json.loads((out / "result.json").read_text())
    assert res["status"] == "success" and res["tracking"] is None and res["baseline"] is None
    assert set(res["files"]) == {"plan.csv", "result.json"}
    assert res["estimation"]["rotation_error_deg"] is None
    assert [e["label"] for e in res["detections"]["initial"]["entities"]] == [
        "sphere[0]", "sphere[1]", "sphere[2]"]
    assert {p.name for p in (out / "figures").iterdir()} >= {"detections_initial.png",
                                                              "detections_desired.png"}
    assert (out / "report.html").is_file()  # drawn with the estimated poses


def test_images_option_with_true_poses_estimates_and_tracks(tmp_path, capsys):
    d = scene("paper_three_spheres.yaml", colours=True)
    for which in ("initial", "desired"):
        oracle_png(tmp_path / f"{which}.png", d, which)
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    code = main(["estimate", str(path), "--images", str(tmp_path / "initial.png"),
                 str(tmp_path / "desired.png"), "--json"])
    est = json.loads(capsys.readouterr().out)
    assert code == 0 and est["measurement"] == "images" and est["detections"]["desired"]
    assert est["rotation_error_deg"] < 3.0  # calibration error ~2.5-5 %, as the analytic path
    out = tmp_path / "out"
    code = main(["solve", str(path), "-o", str(out), "--no-figures", "--images",
                 str(tmp_path / "initial.png"), str(tmp_path / "desired.png")])
    text = capsys.readouterr().out
    res = json.loads((out / "result.json").read_text())
    assert "s* = the features detected in the desired image" in text
    assert res["tracking"] is not None and res["baseline"] is not None  # true poses: simulated
    assert code == (0 if res["status"] == "success" else 1)


def _bad(tmp_path, capsys, d, **oracle):
    path = write_scene(tmp_path, d, **oracle)
    out = tmp_path / "out"
    code = main(["solve", str(path), "-o", str(out), "--no-figures"])
    _, err = capsys.readouterr()
    written = sorted(p.name for p in out.iterdir()) if out.exists() else []
    return code, err.strip(), written


def test_bad_images_exit_2_naming_the_image(tmp_path, capsys):
    d = scene("paper_three_spheres.yaml", colours=True)
    path = write_scene(tmp_path, d)
    good = (tmp_path / "desired.png").read_bytes()
    for name, make, pattern in [
        ("missing", lambda p: p.unlink(), r"desired\.png: no such image file"),
        ("unreadable", lambda p: p.write_bytes(b"\x89PNG junk"), r"desired\.png: cannot read the image"),
        ("wrong size", lambda p: Image.new("RGB", (640, 480)).save(p),
         r"desired\.png: image is 640x480 px, camera\.image_size is 800x600"),
    ]:
        (tmp_path / "desired.png").write_bytes(good)
        make(tmp_path / "desired.png")
        out = tmp_path / f"out_{name.replace(' ', '_')}"
        code = main(["solve", str(path), "-o", str(out)])
        err = capsys.readouterr().err.strip()
        assert code == 2, name
        assert len(err.splitlines()) == 1 and re.search(pattern, err), (name, err)
        assert not any(out.iterdir()), name  # nothing written
    d2 = scene("paper_three_spheres.yaml", colours=True)
    del d2["target"]["spheres"][1]["color"]
    code, err, written = _bad(tmp_path, capsys, d2)
    assert code == 2 and err.endswith("target: give a color to every entity or to none; "
                                      "sphere[1] has none") and written == []


def test_detection_failures_exit_1_naming_entity_and_image(tmp_path, capsys):
    d = scene("paper_three_spheres.yaml", colours=True)
    # sphere[1] missing from both images
    code, err, written = _bad(tmp_path, capsys, d, drop=(1,))
    assert code == 1 and written == []
    assert re.fullmatch(r"vsplan solve: \S+initial\.png: sphere\[1\] \(#1040e0\): not found "
                        r"\(no pixel of its colour\)", err), err
    # a second blob of sphere[0]'s colour
    code, err, written = _bad(tmp_path, capsys, d, extra=[((-8.0, -4.0, 20.0), 3.0, "#e02010")])
    assert code == 1 and written == []
    assert re.fullmatch(r"vsplan solve: \S+initial\.png: sphere\[0\] \(#e02010\): two blobs claim "
                        r"its colour, \d+ px at \(\d+, \d+\) and \d+ px at \(\d+, \d+\)", err), err


def test_sphere_cut_with_too_little_arc_exits_1(tmp_path, capsys):
    d = scene("paper_three_spheres.yaml", colours=True)
    d["poses"]["desired"]["t"] = [11.0, 0.0, 0.0]  # sphere[0]'s centre 20 px left of the image
    path = write_scene(tmp_path, d, poses=False)  # images only: nothing checks the poses
    code = main(["estimate", str(path)])
    err = capsys.readouterr().err.strip()
    assert code == 1
    assert re.fullmatch(r"vsplan estimate: \S+desired\.png: sphere\[0\]: cut by the image border, "
                        r"\d+ % of its outline left \(needs 50 %\)", err), err


def test_missing_poses_without_images_is_invalid(tmp_path, capsys):
    d = scene("paper_three_spheres.yaml", colours=False)
    path = write_scene(tmp_path, d, images=False, poses=False)
    assert main(["validate", str(path)]) == 2
    assert "poses: required key is missing (it may be omitted only when images are given)" in \
        capsys.readouterr().err
