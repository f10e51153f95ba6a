"""The interactive report (issue #19): OUT/report.html, checked in a real browser.

The two paper scenes are solved once each through the command line (no figures). Without a
browser, on both: one self-contained page within the size budget, written atomically, by
`vsplan solve` (not with --no-report) and by `vsplan report OUT` from the saved files alone;
bad OUT exits 2, a missing plotly exits 1 naming the fix; display thinning keeps each curve's
extremes; every trace is valid for plotly's schema. In headless Chromium (Playwright, the
system browser), on the §4.1 scene and on a failed job's outputs (the slider then scrubs the
baseline): no console error and no request but the file itself; one 3-D trace per entity,
obstacle and camera path; the slider's end puts the camera marker at the last row of
tracking.csv / baseline.csv (read here with the csv module), the image panel's sphere outline
at the ray-cast silhouette extremes (tests/oracles.py) of that pose and the points at their
pinhole projections. The screenshot goes to
VSPLAN_SCREENSHOT when set (docs/report.png).
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from oracles import project_point_pixel, sphere_pixel_extremes
from cli_run import copy_data, moved_data, run_cli
from vsplan import report
from vsplan.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENES = {"three": ROOT / "scenarios" / "paper_three_spheres.yaml",
          "obstacle": ROOT / "scenarios" / "paper_sphere_points_obstacle.yaml"}
BUDGET_BYTES = 6_000_000
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"]
HOW_TO_GET_CHROMIUM = ("no Chromium found (looked for $VSPLAN_CHROMIUM, chromium, "
                       "chromium-browser, google-chrome); install it with "
                       "'sudo apt-get install chromium' (Debian) or set VSPLAN_CHROMIUM=/path")


@pytest.fixture(scope="module")
def solved_all(tmp_path_factory):
    out = {}
    for name, path in SCENES.items():
        d = tmp_path_factory.mktemp(name)
        code, stdout, stderr = run_cli(["solve", str(path), "-o", str(d), "--no-figures"])
        assert code == 0, stderr
        out[name] = {"name": name, "out": d, "stdout": stdout, "scenario": load_scenario(path)}
    return out


@pytest.fixture(scope="module", params=sorted(SCENES))
def solved(request, solved_all):
    return solved_all[request.param]


# --- without a browser ---------------------------------------------------------------------------

def test_solve_writes_one_self_contained_report_within_budget(solved):
    path = solved["out"] / "report.html"
    assert "report" in solved["stdout"] and path.is_file()
    assert path.stat().st_size <= BUDGET_BYTES
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    assert "<script src" not in text and "<link" not in text  # nothing fetched from elsewhere
    assert not [p.name for p in solved["out"].iterdir() if p.name.startswith(".")]  # no temp


def test_report_command_rewrites_it_from_the_saved_files_alone(solved, tmp_path):
    copy = moved_data(solved["out"], tmp_path / "moved")
    code, stdout, stderr = run_cli(["report", str(copy)])
    assert code == 0, stderr
    assert (copy / "report.html").read_bytes() == (solved["out"] / "report.html").read_bytes()


def test_report_states_the_robots_verdict(solved, tmp_path):
    copy = copy_data(solved["out"], tmp_path / "arm")
    js = json.loads((copy / "result.json").read_text())
    js["robot"] = {"model": "ur5", "satisfied": False, "samples": 501,
                   "min_manipulability": 0.012,
                   "first_violation": {"message": "joint q1 (shoulder_pan_joint) upper: -0.26 "
                                       "rad at w≈1.00 (violated from w≈0.39)"}}
    (copy / "result.json").write_text(json.dumps(js))
    assert run_cli(["report", str(copy)])[0] == 0
    text = (copy / "report.html").read_text(encoding="utf-8")
    assert "ur5 cannot follow the free-camera plan: joint q1 (shoulder_pan_joint) upper" in text


def test_report_shows_the_believed_intrinsics_against_the_true_k(solved):
    """The intrinsics table (px, 2 decimals): the K of result.json, the scenario file's
    K_estimated and true K (read here with yaml), the error believed - true."""
    import re

    import yaml

    text = (solved["out"] / "report.html").read_text(encoding="utf-8")
    table = text[text.index('<section id="intrinsics">'):]
    table = table[: table.index("</section>")]
    K = json.loads((solved["out"] / "result.json").read_text())["estimation"]["K"]
    cam = yaml.safe_load(SCENES[solved["name"]].read_text())["camera"]
    for name, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
        row = re.search(rf"<tr><th>{name}</th>(.*?)</tr>", table).group(1)
        cells = [float(c) for c in re.findall(r"<td>([^<]*)</td>", row)]
        expect = [cam["K_estimated"][i][j], K[i][j], cam["K"][i][j], K[i][j] - cam["K"][i][j]]
        assert [cells[0], cells[1], cells[-2], cells[-1]] == pytest.approx(expect, abs=0.006)


def test_no_report_removes_an_earlier_one(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.html").write_text("stale")
    code, _, stderr = run_cli(["solve", str(SCENES["three"]), "-o", str(out), "--no-figures",
                            "--no-report"])
    assert code == 0, stderr
    assert not (out / "report.html").exists()  # it would show another run


@pytest.mark.parametrize("case", ["no_dir", "empty", "bad_json"])
def test_report_without_usable_outputs_exits_2_with_one_line(case, tmp_path):
    d = tmp_path / "out"
    if case != "no_dir":
        d.mkdir()
    if case == "bad_json":
        (d / "result.json").write_text("{not json")
    code, stdout, stderr = run_cli(["report", str(d)])
    assert code == 2 and stdout == ""
    assert len(stderr.strip().splitlines()) == 1 and stderr.startswith("vsplan report: ")
    assert not (d / "report.html").exists()


def _edit_json(d: Path, edit) -> None:
    js = json.loads((d / "result.json").read_text())
    edit(js)
    (d / "result.json").write_text(json.dumps(js))


def _edit_csv(d: Path, name: str, row: int, column: str, value: str) -> None:
    rows = list(csv.reader(io.StringIO((d / name).read_text())))
    rows[row][rows[0].index(column)] = value
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    (d / name).write_text(buf.getvalue())


# Hand-edited outputs that were internal errors (exit 1): (edit, what the line names)
EDITS = {
    "K_text": (lambda d: _edit_json(d, lambda js: js["estimation"].__setitem__("K", "bad")),
               "result.json"),
    "R_2x2": (lambda d: _edit_json(d, lambda js: js["estimation"]["views"]["initial"]
                                   .__setitem__("R", [[1, 2], [3, 4]])), "result.json"),
    "tracking_text": (lambda d: _edit_json(d, lambda js: js.__setitem__("tracking", "x")),
                      "tracking"),
    "files_text": (lambda d: _edit_json(d, lambda js: js.__setitem__("files", "result.json")),
                   "files"),
    "t_nan": (lambda d: _edit_csv(d, "tracking.csv", 2, "t", "nan"), "tracking.csv"),
    "R_not_rotation": (lambda d: _edit_csv(d, "baseline.csv", 3, "r11", "7"), "baseline.csv"),
    "plan_R_not_rotation": (lambda d: _edit_csv(d, "plan.csv", 2, "r22", "7"),
                            "plan.csv: data row 2: expected a rotation matrix"),
    "plan_t_inf": (lambda d: _edit_csv(d, "plan.csv", 4, "ty", "inf"),
                   "plan.csv: data row 4: pose t must be 3 finite numbers"),
}


@pytest.mark.parametrize("case", sorted(EDITS))
def test_malformed_saved_outputs_exit_2_naming_the_file(case, solved_all, tmp_path):
    copy = copy_data(solved_all["three"]["out"], tmp_path / "edited")
    edit, named = EDITS[case]
    edit(copy)
    for command in ("report", "plot"):
        code, stdout, stderr = run_cli([command, str(copy)])
        assert code == 2 and "internal error" not in stderr, stderr
        assert len(stderr.strip().splitlines()) == 1 and named in stderr, stderr


def test_missing_plotly_exits_1_naming_the_fix(solved, tmp_path, monkeypatch):
    copy = copy_data(solved["out"], tmp_path / "copy")
    monkeypatch.setitem(sys.modules, "plotly", None)  # plotly is not installed
    code, _, stderr = run_cli(["report", str(copy)])
    assert code == 1 and "pip install 'vsplan[report]'" in stderr
    assert len(stderr.strip().splitlines()) == 1 and not (copy / "report.html").exists()


def test_display_thinning_keeps_ends_kept_steps_and_every_bucket_extreme():
    rng = np.random.default_rng(0)
    y = np.cumsum(rng.normal(size=20000))
    y[12345] = -1e3  # a one-sample dip must survive
    idx = report.display_indices(len(y), 1500, keep=[777], series=[y])
    assert len(idx) <= 1500 + 2 and np.all(np.diff(idx) > 0)
    assert {0, len(y) - 1, 777, 12345} <= set(idx.tolist())
    assert y[idx].min() == y.min() and y[idx].max() == y.max()
    assert np.array_equal(report.display_indices(10, 1500), np.arange(10))


def test_every_trace_is_valid_for_plotlys_schema(solved):
    import plotly.graph_objects as go

    o = report.load_outputs(solved["out"])
    for fig in (report.scene_figure(o), report.image_figure(o), report.margins_figure(o)):
        go.Figure(data=fig["data"], layout=fig["layout"])  # raises on an unknown property


# --- in a browser ------------------------------------------------------------------------------

def _chromium() -> str | None:
    for c in (os.environ.get("VSPLAN_CHROMIUM"), "chromium", "chromium-browser",
              "google-chrome"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    exe = _chromium()
    if exe is None:  # .ci/run installs it; there, VSPLAN_NO_SKIP turns this skip into a failure
        pytest.skip(HOW_TO_GET_CHROMIUM)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")), executable_path=exe,
            args=CHROMIUM_FLAGS, headless=True, viewport={"width": 1400, "height": 1000})
        yield ctx
        ctx.close()


def _open(browser, html_path: Path) -> dict:
    """Load a report; collect console errors, page errors and every request made."""
    page = browser.new_page()
    log = {"page": page, "errors": [], "requests": []}
    page.on("console", lambda m: m.type == "error" and log["errors"].append(m.text))
    page.on("pageerror", lambda e: log["errors"].append(str(e)))
    page.on("request", lambda r: log["requests"].append(r.url))
    page.goto(html_path.as_uri())
    page.wait_for_function("window.vsplanReady === true", timeout=120_000)
    return log


@pytest.fixture(scope="module")
def loaded(browser, solved_all):
    # the §4.1 scene: a sphere, points and a box (one page load costs 6-15 s of software WebGL)
    solved = solved_all["obstacle"]
    log = _open(browser, solved["out"] / "report.html")
    yield {**log, **solved}
    log["page"].close()


def _traces(page, div: str) -> list[dict]:
    return page.evaluate(f"""() => document.getElementById('{div}').data.map(t => ({{
        name: t.name, meta: t.meta || {{}}, x: Array.from(t.x || []), y: Array.from(t.y || []),
        z: Array.from(t.z || [])}}))""")


def _last_row(path: Path) -> dict:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: float(v) for k, v in rows[-1].items() if k != "phase"}


def test_page_makes_no_request_and_logs_no_error(loaded):
    assert loaded["errors"] == []
    assert loaded["requests"] == [(loaded["out"] / "report.html").as_uri()]


def test_scene_has_one_trace_per_entity_obstacle_and_path(loaded):
    sc = loaded["scenario"]
    traces = _traces(loaded["page"], "vsplan-scene")
    ids = {role: [t["meta"].get("id") for t in traces if t["meta"].get("role") == role]
           for role in ("entity", "obstacle", "path")}
    assert ids["entity"] == sc.target.labels
    assert len(ids["obstacle"]) == len(sc.obstacles) == len(set(ids["obstacle"]))
    assert sorted(ids["path"]) == ["baseline", "plan", "tracking"]


def test_screenshot_mid_run(loaded, tmp_path):
    page = loaded["page"]
    page.evaluate("""() => { const s = document.getElementById('vsplan-slider');
        s.value = Math.round(0.3 * s.max); s.dispatchEvent(new Event('input')); }""")
    page.wait_for_timeout(500)
    shot = tmp_path / "report.png"
    page.screenshot(path=str(shot))  # the viewport: scene, image, slider, first margins
    from PIL import Image

    with Image.open(shot) as im:
        rgb = np.asarray(im.convert("RGB"), dtype=float)
    box = page.evaluate("""() => { const r = document.getElementById('vsplan-scene')
        .getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom].map(Math.round); }""")
    scene = rgb[box[1]:box[3], box[0]:box[2]]
    assert np.any(scene < 200, axis=2).mean() > 0.01  # the WebGL scene was drawn
    target = os.environ.get("VSPLAN_SCREENSHOT")
    if target:
        shutil.copyfile(shot, target)


def test_slider_end_shows_the_last_tracking_row_and_its_exact_image(loaded, record_error):
    page, sc = loaded["page"], loaded["scenario"]
    page.locator("#vsplan-slider").press("End")  # the keyboard, as a reader would
    page.wait_for_timeout(300)
    row = _last_row(loaded["out"] / "tracking.csv")
    t = np.array([row["tx"], row["ty"], row["tz"]])
    R = np.array([[row[f"r{i}{j}"] for j in (1, 2, 3)] for i in (1, 2, 3)])
    cam = [tr for tr in _traces(page, "vsplan-scene") if tr["meta"].get("role") == "camera"]
    assert len(cam) == 1
    marker = np.array([cam[0]["x"][0], cam[0]["y"][0], cam[0]["z"][0]])
    assert np.max(np.abs(marker - t)) <= 1e-6, (marker, t)
    label = page.locator("#vsplan-time").text_content()
    assert f"t = {row['t']:.2f} s" in label
    image = {tr["meta"]["id"]: tr for tr in _traces(page, "vsplan-image")
             if tr["meta"].get("role") == "image-entity"}
    assert list(image) == sc.target.labels
    K = sc.camera.K
    for lab, e in zip(sc.target.labels, sc.target.entities):
        C = R.T @ (np.asarray(e.center, float) - t)  # the entity in the camera frame
        u, v = np.array(image[lab]["x"], float), np.array(image[lab]["y"], float)
        if e.radius > 0:
            ext = sphere_pixel_extremes(K, C[None], [e.radius])[0]
            err = np.max(np.abs([u.min() - ext[0], u.max() - ext[1], v.min() - ext[2],
                                 v.max() - ext[3]]))
            record_error("report sphere outline vs ray-cast extremes (px)", err)
        else:
            err = float(np.max(np.abs(np.array([u[0], v[0]]) - project_point_pixel(K, C))))
            record_error("report point vs pinhole projection (px)", err)
        assert err <= 0.5, (lab, err)


def test_failed_job_report_shows_what_it_has(browser, solved_all, tmp_path):
    # as `vsplan solve` leaves an infeasible job: no plan.csv, no tracking.csv
    copy = copy_data(solved_all["three"]["out"], tmp_path / "failed")
    js = json.loads((copy / "result.json").read_text())
    js.update(status="infeasible", plan=None, tracking=None, files=["baseline.csv", "result.json"])
    (copy / "result.json").write_text(json.dumps(js))
    (copy / "plan.csv").unlink()
    (copy / "tracking.csv").unlink()
    code, _, stderr = run_cli(["report", str(copy)])
    assert code == 0, stderr
    log = _open(browser, copy / "report.html")
    try:
        assert log["errors"] == []
        paths = [t["meta"].get("id") for t in _traces(log["page"], "vsplan-scene")
                 if t["meta"].get("role") == "path"]
        assert paths == ["baseline"]
        log["page"].locator("#vsplan-slider").press("End")  # it scrubs the baseline now
        log["page"].wait_for_timeout(300)
        row = _last_row(copy / "baseline.csv")
        cam = [t for t in _traces(log["page"], "vsplan-scene") if t["meta"].get("role") == "camera"]
        marker = np.array([cam[0]["x"][0], cam[0]["y"][0], cam[0]["z"][0]])
        assert np.max(np.abs(marker - [row["tx"], row["ty"], row["tz"]])) <= 1e-6
    finally:
        log["page"].close()


@pytest.fixture(scope="module")
def ur5_solved(tmp_path_factory):
    """A UR5 scene whose free-camera plan takes q1 past its limit: the execution stops there."""
    from robot_scenes import ur5_q1_data

    d = tmp_path_factory.mktemp("ur5")
    data = ur5_q1_data()
    (d / "ur5.yaml").write_text(json.dumps(data))  # JSON is YAML
    code, _, stderr = run_cli(["solve", str(d / "ur5.yaml"), "-o", str(d), "--no-figures"])
    assert code == 1 and "joint q1 (shoulder_pan_joint) upper limit" in stderr
    return d, data


def test_robot_report_of_solve_is_the_one_of_the_saved_files(ur5_solved, tmp_path):
    """`vsplan solve` gives the report the numbers it wrote (results.csv_tables), `vsplan
    report` parses the files: the same page, joints files included."""
    d, _ = ur5_solved
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in json.loads((d / "result.json").read_text())["files"]:
        shutil.copyfile(d / name, copy / name)
    assert {"joints.csv", "baseline_joints.csv"} <= {p.name for p in copy.iterdir()}
    code, _, stderr = run_cli(["report", str(copy)])
    assert code == 0, stderr
    assert (copy / "report.html").read_bytes() == (d / "report.html").read_bytes()


def test_robot_report_has_a_joints_panel_against_the_urdf_limits(browser, ur5_solved):
    import xml.etree.ElementTree as ET

    import plotly.graph_objects as go

    d, data = ur5_solved
    fig = report.joints_figure(report.load_outputs(d))
    go.Figure(data=fig["data"], layout=fig["layout"])  # raises on an unknown property
    urdf = [j.find("limit") for j in ET.parse(ROOT / "vsplan" / "robots" / "ur5.urdf").getroot()
            .iter("joint") if j.get("type") == "revolute"]
    margin = data["robot"]["joint_margin"]
    log = _open(browser, d / "report.html")
    page = log["page"]
    try:
        assert log["errors"] == []
        traces = _traces(page, "vsplan-joints")
        executed = {t["meta"]["joint"]: t for t in traces
                    if t["meta"].get("role") == "joint" and t["meta"]["run"] == "tracking"}
        last = _last_row(d / "joints.csv")
        assert sorted(executed) == list(range(len(urdf)))
        for i, t in executed.items():  # the curve ends at the last row of joints.csv
            assert abs(t["x"][-1] - last["t"]) < 1e-5
            assert abs(t["y"][-1] - last[f"q{i + 1}"]) < 1e-6
        stops = [t for t in traces if t["meta"].get("role") == "joint-stop"]
        assert {t["meta"]["run"] for t in stops} == {"tracking", "baseline"}
        shapes = page.evaluate("() => document.getElementById('vsplan-joints').layout.shapes"
                               ".map(s => ({name: s.name, y0: s.y0, x0: s.x0}))")
        for i, lim in enumerate(urdf):
            lo, hi = float(lim.get("lower")), float(lim.get("upper"))
            got = sorted(s["y0"] for s in shapes if s["name"] == f"limit q{i + 1}")
            assert np.allclose(got, [lo, lo + margin, hi - margin, hi], atol=1e-12), (i, got)
        page.locator("#vsplan-slider").press("End")
        page.wait_for_timeout(300)
        shapes = page.evaluate("() => document.getElementById('vsplan-joints').layout.shapes"
                               ".map(s => ({name: s.name, y0: s.y0, x0: s.x0}))")
        instants = [s["x0"] for s in shapes if s["name"] == "instant joints"]
        assert len(instants) == len(urdf) and np.allclose(instants, last["t"], atol=1e-9)
        arm = [t for t in _traces(page, "vsplan-scene") if t["meta"].get("role") == "arm"]
        row = _last_row(d / "tracking.csv")  # the arm at the instant ends at the camera
        assert len(arm) == 1 and np.max(np.abs(
            [arm[0][c][-1] - row[f"t{c}"] for c in "xyz"])) < 1e-3
    finally:
        page.close()
