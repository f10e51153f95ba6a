"""`vsplan solve` end to end on the paper's scenes, and the files it writes (docs/design.md §5).

Each paper scene is solved once (module fixtures): the three-sphere scene through the command
line, the obstacle scene through the Python API. The written files are then re-checked by
oracles that share no code with vsplan: ray-cast silhouettes (tests/oracles.py) at steps of
tracking.csv / baseline.csv for the field of view, the occlusion and the measured features;
plain perspective for the points; the camera centre against the box by its own arithmetic;
lines of sight against the box by a slab test; poses against scipy's rotations.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import oracles
from visibility_oracle import segments_hit_box
from vsplan import pipeline, results
from vsplan.cli import main
from vsplan.scenario import dump_scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent
THREE = ROOT / "scenarios" / "paper_three_spheres.yaml"
OBSTACLE = ROOT / "scenarios" / "paper_sphere_points_obstacle.yaml"
TRACK_PREFIX = ("t,w,tx,ty,tz,r11,r12,r13,r21,r22,r23,r31,r32,r33,vx,vy,vz,wx,wy,wz").split(",")


def _strict_json(path: Path) -> dict:
    def bad(token):
        raise ValueError(f"non-standard JSON constant {token}")
    return json.loads(path.read_text(), parse_constant=bad)


def _read_csv(path: Path) -> tuple[list[str], list[dict]]:
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames), list(reader)


def _pose(row: dict) -> tuple[np.ndarray, np.ndarray]:
    R = np.array([float(row[f"r{i}{j}"]) for i in (1, 2, 3) for j in (1, 2, 3)]).reshape(3, 3)
    return R, np.array([float(row[k]) for k in ("tx", "ty", "tz")])


@pytest.fixture(scope="module")
def three(tmp_path_factory):
    out = tmp_path_factory.mktemp("three")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["solve", str(THREE), "-o", str(out), "--no-figures",
                     "--no-report"])  # figures: test_plots, report: test_report
    return {"code": code, "stdout": buf.getvalue(), "out": out, "scene": load_scenario(THREE),
            "json": _strict_json(out / "result.json")}


@pytest.fixture(scope="module")
def obstacle(tmp_path_factory):
    out = tmp_path_factory.mktemp("obstacle")
    lines: list[str] = []
    result = pipeline.solve(OBSTACLE, out, progress=lines.append)
    return {"result": result, "lines": lines, "out": out, "scene": load_scenario(OBSTACLE),
            "json": _strict_json(out / "result.json")}


# --- outcome on the paper scenes ------------------------------------------------------------------

@pytest.mark.parametrize("case", ["three", "obstacle"])
def test_paper_scene_succeeds_with_small_final_error(case, request, record_error):
    d = request.getfixturevalue(case)
    js, scene = d["json"], d["scene"]
    assert js["status"] == "success", js["reason"]
    tr = js["tracking"]
    dist = float(np.linalg.norm(scene.initial.t - scene.desired.t))
    assert tr["initial_distance"] == pytest.approx(dist)
    record_error(f"pipeline {case}: final translation error (% of distance)",
                 100 * tr["final_translation_error"] / dist)
    record_error(f"pipeline {case}: final rotation error (deg)", tr["final_rotation_error_deg"])
    assert tr["final_translation_error"] < 0.005 * dist
    assert tr["final_rotation_error_deg"] < 0.5
    assert tr["success"] and tr["violations"] == []
    assert all(v >= 0 for v in tr["min_margin"].values())


def test_three_sphere_baseline_makes_spheres_overlap(three):
    assert three["code"] == 0
    viol = three["json"]["baseline"]["violations"]
    assert any(v["kind"] == "occlusion" and v["worst_margin"] < 0 for v in viol)


def test_obstacle_baseline_hits_the_box(obstacle):
    viol = obstacle["json"]["baseline"]["violations"]
    assert any(v["kind"] == "collision" and "box" in v["constraint"] for v in viol), viol


def test_progress_lines_and_summary(three, obstacle):
    text = three["stdout"]
    for stagename in ("validate", "estimate", "plan", "track", "baseline", "write"):
        assert any(line.startswith(stagename) and " s  " in line for line in text.splitlines()), stagename
    assert "status: success" in text and "min margin" in text and "occlusion (deg)" in text
    assert [line.split()[0] for line in obstacle["lines"]] == [
        "validate", "estimate", "plan", "goal", "track", "baseline", "write"]


# --- files -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("case", ["three", "obstacle"])
def test_result_json_follows_design(case, request):
    d = request.getfixturevalue(case)
    js, scene = d["json"], d["scene"]
    src = THREE if case == "three" else OBSTACLE
    assert js["scenario"]["name"] == scene.name
    assert js["scenario"]["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert Path(js["scenario"]["file"]).resolve() == src.resolve()
    est = js["estimation"]
    for key in ("converged", "iterations", "rotation_error_deg", "translation_error", "R", "t"):
        assert key in est
    # R, t is F* in F° in the sense of docs/design.md §3: R = R°^T R*, t = R°^T (t* - t°).
    R0, t0 = scene.initial.R, scene.initial.t
    R_true, t_true = R0.T @ scene.desired.R, R0.T @ (scene.desired.t - t0)
    angle = np.degrees(Rotation.from_matrix(np.array(est["R"]).T @ R_true).magnitude())
    assert angle == pytest.approx(est["rotation_error_deg"], abs=1e-6) and angle < 2.0
    assert np.linalg.norm(np.array(est["t"]) - t_true) == pytest.approx(est["translation_error"], abs=1e-6)
    plan = js["plan"]
    for key in ("solver", "solver_status", "success", "iterations", "build_time_s", "solve_time_s",
                "objective", "degree", "collocation", "min_margin", "dense_check"):
        assert key in plan
    assert set(plan["dense_check"]) >= {"samples", "worst_constraint", "worst_margin", "satisfied"}
    for run in ("tracking", "baseline"):
        for key in ("success", "steps", "final_translation_error", "final_rotation_error_deg",
                    "final_feature_error_px", "min_margin", "violations"):
            assert key in js[run], (run, key)
        assert set(js[run]["min_margin"]) >= {"depth", "fov", "occlusion", "collision"}
        for v in js[run]["violations"]:
            assert set(v) >= {"constraint", "entities", "first_time_s", "worst_margin"}
    assert set(js["timings"]) >= {"validate_s", "estimate_s", "plan_s", "track_s", "baseline_s"}
    assert js["files"] == ["plan.csv", "tracking.csv", "baseline.csv", "result.json"]
    assert sorted(p.name for p in d["out"].iterdir()) == sorted(js["files"])  # no temp file left


@pytest.mark.parametrize("case", ["three", "obstacle"])
def test_plan_csv(case, request, record_error):
    d = request.getfixturevalue(case)
    header, rows = _read_csv(d["out"] / "plan.csv")
    assert ",".join(header) == "w,tx,ty,tz,qx,qy,qz,r11,r12,r13,r21,r22,r23,r31,r32,r33"
    assert len(rows) >= 201
    w = np.array([float(r["w"]) for r in rows])
    np.testing.assert_allclose(w, np.linspace(0, 1, len(rows)), atol=1e-12)
    worst = 0.0
    R_p = np.array(d["json"]["plan"]["pivot"]["R"])  # q is relative to the path's pivot
    for r in rows:
        R, t = _pose(r)
        q = np.array([float(r[k]) for k in ("qx", "qy", "qz")])
        # Cayley (docs/math.md §6), written here independently: R = R_p (I - [q]x)^-1 (I + [q]x).
        Q = np.array([[0, -q[2], q[1]], [q[2], 0, -q[0]], [-q[1], q[0], 0]])
        worst = max(worst, np.abs(R_p @ np.linalg.solve(np.eye(3) - Q, np.eye(3) + Q) - R).max())
    record_error("plan.csv: R vs pivot and Cayley q", worst)
    assert worst < 1e-9
    R0, t0 = _pose(rows[0])
    np.testing.assert_allclose(R0, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(t0, 0, atol=1e-12)
    R1, t1 = _pose(rows[-1])  # the plan ends at the estimate of F* in F°
    est = d["json"]["estimation"]
    np.testing.assert_allclose(R1, est["R"], atol=1e-9)
    np.testing.assert_allclose(t1, est["t"], atol=1e-9)


def test_csv_rows_are_the_plan_and_the_run_sampled_row_by_row(obstacle):
    """plan.csv and tracking.csv are written by vectorised passes (mapped plan evaluations,
    one formatting pass): each row equals the plan sampled at its own w by the one-point
    calls, and every recorded number reads back exactly (shortest round-trip digits)."""
    res, out = obstacle["result"], obstacle["out"]
    plan = res.plan
    rows = np.loadtxt(out / "plan.csv", delimiter=",", skiprows=1)
    worst = 0.0
    for row in rows:
        pose = plan.pose(row[0])
        worst = max(worst, np.abs(row[1:4] - pose.t).max(), np.abs(row[4:7] - plan.cayley(row[0])).max(),
                    np.abs(row[7:16] - pose.R.ravel()).max())
    assert worst < 1e-14  # the mapped evaluation differs from the one-point call by an ulp
    run = res.tracking
    header, recs = _read_csv(out / "tracking.csv")
    assert len(recs) == run.steps
    m = run.s_meas.shape[1]
    kinds = run.check.kind_margins()
    for k in (0, 1, run.steps // 2, run.steps - 1):
        r = recs[k]
        got = [float(r[h]) for h in header[:-1]]
        want = [run.t[k], run.w[k], *run.tvec[k], *run.R[k].ravel(), *run.twist[k],
                *run.s_meas[k], *run.s_ref[k], *(kinds[kind][k] for kind in kinds)]
        assert len(got) == len(want) == 20 + 2 * m + len(kinds)
        np.testing.assert_array_equal(got, want)
        assert r["phase"] in ("track", "regulate")


@pytest.mark.parametrize("case", ["three", "obstacle"])
@pytest.mark.parametrize("name", ["tracking", "baseline"])
def test_tracking_csv_layout(case, name, request):
    d = request.getfixturevalue(case)
    scene, js = d["scene"], d["json"]
    header, rows = _read_csv(d["out"] / f"{name}.csv")
    assert header[:20] == TRACK_PREFIX
    m = scene.target.feature_size
    assert header[20:20 + 2 * m] == [f"s{k}_meas" for k in range(m)] + [f"s{k}_plan" for k in range(m)]
    assert header[-1] == "phase"
    assert len(rows) == js[name]["steps"]
    t = np.array([float(r["t"]) for r in rows])
    np.testing.assert_allclose(np.diff(t), scene.control.dt, atol=1e-9)
    R, tv = _pose(rows[0])  # the true F°, rebuilt by scipy from the file's rotation vector
    np.testing.assert_allclose(tv, scene.initial.t, atol=1e-12)
    rv = Rotation.from_matrix(scene.initial.R).as_rotvec()
    np.testing.assert_allclose(R, Rotation.from_rotvec(rv).as_matrix(), atol=1e-9)
    assert [float(rows[-1][k]) for k in ("vx", "vy", "vz", "wx", "wy", "wz")] == [0.0] * 6
    phases = {r["phase"] for r in rows}
    assert phases == ({"track", "regulate"} if name == "tracking" else {"ibvs"})


# --- oracle re-check of the recorded trajectories ---------------------------------------------------

def _sample_steps(rows: list[dict], kinds: list[str], n: int = 6) -> list[int]:
    """Evenly spaced steps plus, for each kind, the step of its smallest recorded margin."""
    picks = set(np.linspace(0, len(rows) - 1, n).astype(int).tolist())
    for kind in kinds:
        picks.add(int(np.argmin([float(r[f"margin_{kind}"]) for r in rows])))
    return sorted(picks)


def _camera_coords(R, t, P):
    return (np.asarray(P, float) - t) @ R


def _border_distance(mask: np.ndarray) -> float:
    """Pixels between a silhouette's outermost pixel centres and the image border."""
    rows, cols = np.nonzero(mask)
    h, w = mask.shape
    return min(cols.min(), w - 1 - cols.max(), rows.min(), h - 1 - rows.max())


@pytest.mark.parametrize("name", ["tracking", "baseline"])
def test_three_spheres_raycast_recheck(three, name, record_error):
    scene = three["scene"]
    cam = scene.camera
    K, W, H = cam.K, cam.width, cam.height
    _, rows = _read_csv(three["out"] / f"{name}.csv")
    m = scene.target.feature_size
    fov_err = feat_err = 0.0
    overlap_seen = False
    for k in _sample_steps(rows, ["fov", "occlusion"]):
        R, t = _pose(rows[k])
        C = _camera_coords(R, t, scene.target.centers)
        masks = [oracles.raycast_sphere_mask(K, W, H, c, e.radius) for c, e in zip(C, scene.target.entities)]
        # Field of view: the recorded smallest fov margin is the silhouettes' distance to the border.
        fov = float(rows[k]["margin_fov"])
        fov_err = max(fov_err, abs(min(_border_distance(mk) for mk in masks) - fov))
        # Occlusion: silhouettes share no pixel while the recorded margin is clearly positive, and
        # do share pixels where it is clearly negative.
        occ = float(rows[k]["margin_occlusion"])
        shared = max(int(np.count_nonzero(masks[i] & masks[j]))
                     for i in range(len(masks)) for j in range(i + 1, len(masks)))
        if occ > 0.1:
            assert shared == 0, (k, occ, shared)
        if occ < -0.5:
            assert shared > 0, (k, occ)
            overlap_seen = True
        # Measured features: the silhouette's centroid (true K), normalized with the K the run
        # believed (K_estimated, or the refined K of estimation.intrinsics: refine).
        s = np.array([float(rows[k][f"s{i}_meas"]) for i in range(m)])
        Ke = np.array(three["json"]["estimation"]["K"])
        for i, mk in enumerate(masks):
            mo = oracles.mask_moments(mk, K)
            pix = K[:2, :2] @ [mo.xc, mo.yc] + K[:2, 2]
            meas_pix = Ke[:2, :2] @ s[3 * i:3 * i + 2] + Ke[:2, 2]
            feat_err = max(feat_err, np.abs(pix - meas_pix).max())
    record_error(f"three {name}.csv: fov margin vs ray-cast silhouettes (px)", fov_err)
    record_error(f"three {name}.csv: measured centroid vs ray-cast silhouette (px)", feat_err)
    assert fov_err < 0.6  # pixel-centre quantisation
    assert feat_err < 1.2  # centroid noise is clipped at 1 px, plus the pixel grid
    if name == "baseline":
        assert overlap_seen  # the baseline's occlusion violation is real


def _box_distance(p, center, size) -> float:
    """Signed distance from p to an axis-aligned box (own arithmetic)."""
    q = np.abs(np.asarray(p, float) - center) - 0.5 * np.asarray(size, float)
    return float(np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0.0))


def test_obstacle_scene_recheck(obstacle):
    scene = obstacle["scene"]
    box = scene.obstacles[0]
    assert box.kind == "box" and np.allclose(box.R, np.eye(3))
    center, size = np.asarray(box.center, float), np.asarray(box.size, float)
    K, W, H = scene.camera.K, scene.camera.width, scene.camera.height
    ns = len(scene.target.spheres)
    # Tracking: the camera centre never enters the box, no line of sight crosses it, and every
    # entity is in the image (ray-cast sphere, projected points).
    _, rows = _read_csv(obstacle["out"] / "tracking.csv")
    dmin = min(_box_distance(_pose(r)[1], center, size) for r in rows)
    assert dmin > 0
    for k in _sample_steps(rows, ["collision", "fov", "visibility"], n=8):
        R, t = _pose(rows[k])
        for P in scene.target.centers:
            assert not segments_hit_box(t, P, center, size, box.R)[0], k
        C = _camera_coords(R, t, scene.target.centers)
        for c, e in zip(C[:ns], scene.target.spheres):
            assert _border_distance(oracles.raycast_sphere_mask(K, W, H, c, e.radius)) > 0
        uv = oracles.project_point_pixel(K, C[ns:])
        assert np.all((uv > 0) & (uv < [W, H]))
    # Baseline: its recorded collision is real, the camera centre goes into the box.
    _, rows = _read_csv(obstacle["out"] / "baseline.csv")
    inside = [_box_distance(_pose(r)[1], center, size) for r in rows]
    assert min(inside) < 0
    worst = min(v["worst_margin"] for v in obstacle["json"]["baseline"]["violations"]
                if v["kind"] == "collision")
    assert min(inside) == pytest.approx(worst, abs=1e-6)


# --- failures ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def infeasible_file(tmp_path_factory):
    """A valid scene the planner must reject: the shipped one if any, else the three-sphere
    scene asking for an occlusion margin that the true F° has (1.26 deg) and the F° estimated
    from the noisy image does not (1.04 deg)."""
    shipped = sorted((ROOT / "scenarios").glob("*infeasible*.yaml"))
    if shipped:
        return shipped[0]
    scene = load_scenario(THREE)
    m = replace(scene.planner.margins, occlusion_deg=1.15)
    scene = replace(scene, name="three-spheres-infeasible", planner=replace(scene.planner, margins=m))
    path = tmp_path_factory.mktemp("infeasible") / "infeasible.yaml"
    dump_scenario(scene, path)
    return path


def test_infeasible_job_exits_1_and_says_why(infeasible_file, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "tracking.csv").write_text("stale\n")  # from an earlier run: must not survive
    code = main(["solve", str(infeasible_file), "-o", str(out), "--no-figures"])
    cap = capsys.readouterr()
    assert code == 1
    assert "Traceback" not in cap.err + cap.out
    js = _strict_json(out / "result.json")
    assert js["status"] in ("infeasible", "plan_failed")
    assert js["reason"] and js["reason"] in cap.err
    assert js["tracking"] is None and js["plan"]["success"] is False
    assert not (out / "plan.csv").exists() and not (out / "tracking.csv").exists()
    # the report shows what the failed job has (no temp file left)
    assert sorted(p.name for p in out.iterdir()) == sorted(js["files"] + ["report.html"])


def test_plan_command(tmp_path, capsys):
    out = tmp_path / "plan"
    code = main(["plan", str(THREE), "-o", str(out)])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert "dense check" in cap.out and "min margins" in cap.out
    js = _strict_json(out / "result.json")
    assert js["command"] == "plan" and js["status"] == "success"
    assert js["plan"]["success"] and js["tracking"] is None and js["baseline"] is None
    assert sorted(p.name for p in out.iterdir()) == ["plan.csv", "result.json"]


def test_invalid_input_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(THREE.read_text().replace("radius: 2}", "radius: -2}", 1))
    assert main(["solve", str(bad), "-o", str(tmp_path / "o")]) == 2
    assert main(["solve", str(tmp_path / "missing.yaml")]) == 2
    assert main(["solve", str(THREE), "--seed", "-3"]) == 2
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err and "radius" in cap.err
    assert not (tmp_path / "o" / "result.json").exists()


@pytest.mark.parametrize("name", ["result.json", "tracking.csv", "report.html"])
def test_a_directory_in_place_of_an_output_file_exits_2_before_any_work(name, tmp_path, capsys,
                                                                        monkeypatch):
    """OUT/<output file> a directory: refused before any stage runs (the commit failed there
    after the whole job, exit 1, and the earlier result.json was gone)."""
    (tmp_path / "o" / name).mkdir(parents=True)
    (tmp_path / "o" / "plan.csv").write_text("earlier\n")
    monkeypatch.setattr(pipeline, "estimate", lambda *a, **k: pytest.fail("a stage ran"))
    assert main(["solve", str(THREE), "-o", str(tmp_path / "o"), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"o/{name}" in err and "a directory holds the place" in err
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == sorted([name, "plan.csv"])
    assert (tmp_path / "o" / "plan.csv").read_text() == "earlier\n"


def test_injected_stage_failure_is_recorded(monkeypatch, tmp_path):
    """A crash inside a stage becomes that stage's failure status, recorded in result.json."""
    def boom(*args, **kwargs):
        raise RuntimeError("injected")
    monkeypatch.setattr(pipeline, "track", boom)
    monkeypatch.setattr(pipeline, "baseline", boom)
    res = pipeline.solve(THREE, tmp_path, progress=None)
    assert res.status == "tracking_failed" and "injected" in res.reason
    js = _strict_json(tmp_path / "result.json")
    assert js["status"] == "tracking_failed" and "RuntimeError: injected" in js["errors"]["track"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.csv", "result.json"]


def test_write_failure_leaves_no_partial_file(monkeypatch, tmp_path, obstacle):
    """A disk that fills up while baseline.csv is written: OUT keeps the earlier run as it
    was (the new files are staged and moved in together), and no temporary file is left."""
    import os

    result = obstacle["result"]
    real_fsync = os.fsync
    calls = []

    def flaky_fsync(fd):
        calls.append(fd)
        if len(calls) == 3:  # plan.csv, tracking.csv, then baseline.csv
            raise OSError(28, "No space left on device")
        real_fsync(fd)

    (tmp_path / "result.json").write_text("{}")  # an earlier run's
    monkeypatch.setattr(os, "fsync", flaky_fsync)
    with pytest.raises(OSError, match="No space"):
        results.write_result(result, tmp_path)
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]
    assert (tmp_path / "result.json").read_text() == "{}"
    # Writing again succeeds and is whole.
    results.write_result(result, tmp_path)
    js = _strict_json(tmp_path / "result.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(js["files"])


def test_json_never_has_nan():
    text = results.json_text({"a": float("nan"), "b": [float("inf"), np.float64(1.5)], "c": np.int64(3)})
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": 3}


CLOCK_KEYS = {"timings", "build_time_s", "solve_time_s", "dense_check_time_s", "screen_time_s",
              "out_dir"}  # what the machine's clock (or OUT's name) decides, not the seed


def _without_clock(x):
    if isinstance(x, dict):
        return {k: _without_clock(v) for k, v in x.items() if k not in CLOCK_KEYS}
    return [_without_clock(v) for v in x] if isinstance(x, list) else x


def test_same_seed_same_numbers_in_another_process(three, tmp_path):
    """Deterministic: the same scenario and seed solved again in a fresh interpreter (another
    hash seed) writes the same plan.csv, tracking.csv and baseline.csv byte for byte, and the
    same result.json but for the clock's numbers; another seed gives other measurements."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg",
           "PYTHONHASHSEED": "12345"}
    seed = str(three["json"]["seed"])
    for name, s in (("again", seed), ("other", str(int(seed) + 1))):
        proc = subprocess.run([sys.executable, "-m", "vsplan", "solve", str(THREE), "-o",
                               str(tmp_path / name), "--seed", s, "--no-figures", "--no-report"],
                              capture_output=True, text=True, env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr
    for f in ("plan.csv", "tracking.csv", "baseline.csv"):
        assert (tmp_path / "again" / f).read_bytes() == (three["out"] / f).read_bytes(), f
    again = _strict_json(tmp_path / "again" / "result.json")
    assert _without_clock(again) == _without_clock(three["json"])
    other = tmp_path / "other" / "tracking.csv"
    assert other.read_bytes() != (three["out"] / "tracking.csv").read_bytes()
