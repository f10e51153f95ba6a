"""Figures (issue #7): written by `vsplan solve`, redrawn by `vsplan plot` from saved outputs.

The three-sphere scene is solved once (module fixture, through the command line). Checks:
every figure is a valid image of the size asked for and not blank; `vsplan plot` on a copy of
the saved files alone (the scenario file unreachable) redraws the same pixels; what is drawn
is checked against independent geometry: sphere outlines against tangent rays (the silhouette
of a sphere is where rays graze it), frustum corners against plain pinhole projection, entity
colours at the projected centres; the planned features rebuilt from plan.csv against the
ones the servo recorded from the live plan; bad OUT directories exit 2 with one line.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageSequence

from cli_run import copy_data, moved_data, run_cli
from vsplan import plots
from vsplan.geometry import camera_from_parent

ROOT = Path(__file__).resolve().parent.parent
THREE = ROOT / "scenarios" / "paper_three_spheres.yaml"


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    out = tmp_path_factory.mktemp("three")
    code, stdout, stderr = run_cli(["solve", str(THREE), "-o", str(out)])
    return {"out": out, "code": code, "stdout": stdout, "stderr": stderr}


@pytest.fixture(scope="module")
def outputs(solved):
    return plots.load_outputs(solved["out"])


ARMLESS = [n for n in plots.FIGURES if n != "joints"]  # the figures of a scene without a robot


def _pixels(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"), dtype=float)


def _not_blank(rgb: np.ndarray) -> tuple[float, float]:
    """(fraction of pixels that are not white, standard deviation of the intensities)."""
    ink = np.any(rgb < 245, axis=2).mean()
    return float(ink), float(rgb.std())


# --- files ---------------------------------------------------------------------------------------

def test_solve_writes_every_figure_as_a_valid_nonblank_png(solved):
    assert solved["code"] == 0, solved["stderr"]
    assert "figures" in solved["stdout"] and "Traceback" not in solved["stderr"]
    fig_dir = solved["out"] / "figures"
    assert sorted(p.name for p in fig_dir.iterdir()) == sorted(f"{n}.png" for n in ARMLESS)
    for name in ARMLESS:
        w_in, h_in = plots.FIGURES[name]
        path = fig_dir / f"{name}.png"
        with Image.open(path) as im:
            im.verify()  # a complete, valid PNG
        with Image.open(path) as im:
            assert im.format == "PNG"
            assert im.size == (round(w_in * plots.DPI), round(h_in * plots.DPI)), name
        ink, std = _not_blank(_pixels(path))
        assert ink > 0.03 and std > 15, (name, ink, std)
    # result.json is unchanged by the figures: the data files only
    js = json.loads((solved["out"] / "result.json").read_text())
    assert js["files"] == ["plan.csv", "tracking.csv", "baseline.csv", "result.json"]


def test_plot_redraws_the_same_figures_from_the_saved_files_alone(solved, tmp_path):
    copy = moved_data(solved["out"], tmp_path / "moved")
    code, stdout, stderr = run_cli(["plot", str(copy)])
    assert code == 0, stderr
    written = sorted(p.name for p in (copy / "figures").iterdir())
    assert written == sorted(f"{n}.png" for n in ARMLESS)
    for name in ARMLESS:
        a = _pixels(solved["out"] / "figures" / f"{name}.png")
        b = _pixels(copy / "figures" / f"{name}.png")
        assert a.shape == b.shape and np.array_equal(a, b), name


def test_failed_job_gets_the_figures_its_outputs_allow(solved, tmp_path):
    # as `vsplan solve` writes an infeasible job: no plan.csv, no tracking.csv
    copy = copy_data(solved["out"], tmp_path / "failed")
    js = json.loads((copy / "result.json").read_text())
    js.update(status="infeasible", plan=None, tracking=None, files=["baseline.csv", "result.json"])
    (copy / "result.json").write_text(json.dumps(js))
    (copy / "plan.csv").unlink()
    (copy / "tracking.csv").unlink()
    code, _, stderr = run_cli(["plot", str(copy)])
    assert code == 0, stderr
    assert sorted(p.stem for p in (copy / "figures").iterdir()) == sorted(
        ["scene", "view_initial", "view_desired", "image_baseline", "margins_execution",
         "errors_velocities"])


@pytest.mark.parametrize("case", ["no_dir", "empty", "bad_json", "no_scenario_data", "missing_csv",
                                  "bad_csv"])
def test_plot_without_usable_outputs_exits_2_with_one_line(case, solved, tmp_path):
    d = tmp_path / "out"
    if case != "no_dir":
        d.mkdir()
    if case == "bad_json":
        (d / "result.json").write_text("{not json")
    if case in ("no_scenario_data", "missing_csv", "bad_csv"):
        copy_data(solved["out"], d)
    if case == "no_scenario_data":
        js = json.loads((d / "result.json").read_text())
        del js["scenario"]["data"]
        (d / "result.json").write_text(json.dumps(js))
    if case == "missing_csv":
        (d / "tracking.csv").unlink()
    if case == "bad_csv":
        text = (d / "baseline.csv").read_text().splitlines()
        (d / "baseline.csv").write_text("\n".join(text[:3] + ["1,2,oops"] + text[3:]) + "\n")
    code, stdout, stderr = run_cli(["plot", str(d)])
    assert code == 2
    assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr
    assert stderr.startswith("vsplan plot: ")
    expect = {"no_dir": "no such directory", "empty": "no result.json", "bad_json": "JSON",
              "no_scenario_data": "no scenario data", "missing_csv": "tracking.csv",
              "bad_csv": "baseline.csv"}[case]
    assert expect in stderr
    assert not (d / "figures").exists()


def test_plan_command_removes_figures_of_an_earlier_run(tmp_path):
    d = tmp_path / "out"
    (d / "figures").mkdir(parents=True)
    (d / "figures" / "scene.png").write_bytes(b"stale")
    (d / "figures" / "notes.txt").write_text("mine")
    code, _, stderr = run_cli(["plan", str(THREE), "-o", str(d)])
    assert code == 0, stderr
    assert not (d / "figures" / "scene.png").exists()  # it would show another run
    assert (d / "figures" / "notes.txt").read_text() == "mine"  # not ours: kept


def test_pdf_svg_and_animation(outputs, tmp_path, monkeypatch):
    fig = plots.make_figure(outputs, "view_initial")
    pdf = plots.save_figure(fig, tmp_path / "v.pdf", "pdf")
    assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 2000
    svg = plots.save_figure(fig, tmp_path / "v.svg", "svg")
    root = ET.parse(svg).getroot()
    assert root.tag.endswith("svg") and "sphere[0]" in svg.read_text()
    with pytest.raises(ValueError, match="format"):
        plots.write_figures(tmp_path, "jpg", outputs=outputs)
    monkeypatch.setattr(plots, "ANIMATION_FRAMES", 6)
    paths = plots.write_animation(outputs, tmp_path / "anim", "baseline")
    assert paths[0].suffix == ".gif"
    with Image.open(paths[0]) as im:
        frames = [f.convert("RGB") for f in ImageSequence.Iterator(im)]
        assert im.size == (round(8.0 * plots.ANIMATION_DPI), round(6.6 * plots.ANIMATION_DPI))
    n_viol = len(outputs.baseline.violations)
    assert 6 <= len(frames) <= 6 + 2 + n_viol  # first, last and each violation's worst step
    assert not np.array_equal(np.asarray(frames[0]), np.asarray(frames[-1]))  # it moves


# --- what is drawn, against independent geometry -------------------------------------------------

def test_sphere_outlines_are_the_silhouettes(outputs):
    """Every outline point's ray grazes its sphere: distance(centre, ray) = radius."""
    sc = outputs.scenario
    K = sc.camera.K
    Kinv = np.linalg.inv(K)
    worst = 0.0
    for pose in (sc.initial, sc.desired, outputs.baseline.poses[3]):
        C = camera_from_parent(pose, sc.target.centers)
        for c, e in zip(C, sc.target.entities):
            P = plots._sphere_outline_px(K, c, e.radius, n=64)
            d = np.hstack([P, np.ones((len(P), 1))]) @ Kinv.T
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            dist = np.linalg.norm(np.cross(d, c), axis=1)
            worst = max(worst, float(np.max(np.abs(dist - e.radius))) / e.radius)
    assert worst < 1e-9


def test_frustum_corners_project_to_the_image_corners(outputs):
    sc = outputs.scenario
    cam = sc.camera
    for pose in (sc.initial, sc.desired):
        segs = plots._frustum_segments(outputs, pose, 3.0)
        corners = np.array([s[1] for s in segs[:4]])
        assert np.allclose([s[0] for s in segs[:4]], pose.t)  # from the camera centre
        Pc = (corners - pose.t) @ pose.R  # plain pinhole
        uv = (Pc @ cam.K.T)[:, :2] / Pc[:, 2:3]
        assert np.allclose(uv, [[0, 0], [cam.width, 0], [cam.width, cam.height],
                                [0, cam.height]], atol=1e-9)
        assert np.allclose(np.max(np.linalg.norm(corners - pose.t, axis=1)), 3.0)


def test_planned_features_rebuilt_from_saved_files_match_the_live_plan(outputs):
    """The servo recorded s_p(w) from the live plan (CasADi, in memory); the figures rebuild it
    from plan.csv and the estimated F° in result.json."""
    run = outputs.tracking
    sel = np.array([p == "track" for p in run.phase]) & (run.w <= outputs.plan_w[-1])
    S = outputs.plan_features
    rebuilt = np.column_stack([np.interp(run.w[sel], outputs.plan_w, S[:, j])
                               for j in range(S.shape[1])])
    assert sel.sum() > 500
    assert np.max(np.abs(rebuilt - run.s_ref[sel])) < 2e-4  # linear interpolation on 201 rows
    assert np.max(np.abs(S[0] - run.s_ref[0])) < 1e-9  # w = 0 exactly


def test_entity_colours_are_the_same_in_every_figure(outputs):
    labels = outputs.scenario.target.labels
    from matplotlib.colors import to_rgb

    seen = set()
    for name in plots.figure_names(outputs):
        fig = plots.make_figure(outputs, name)
        legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
        for leg in legends:
            for text, handle in zip(leg.get_texts(), leg.legend_handles):
                head = text.get_text().split(" ")[0].split("/")[0]
                if head in labels:
                    i = labels.index(head)
                    col = handle.get_color() if hasattr(handle, "get_color") else None
                    assert col is not None and to_rgb(col) == to_rgb(plots.entity_color(i)), (
                        name, text.get_text())
                    seen.add((name, head))
    assert {n for n, _ in seen} >= {"scene", "view_initial", "image_trajectories",
                                    "margins_plan", "margins_execution", "errors_velocities"}


def test_view_paints_each_sphere_where_the_pinhole_puts_its_centre(outputs):
    from matplotlib.colors import to_rgb

    sc = outputs.scenario
    fig = plots.make_figure(outputs, "view_initial")
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].astype(float)
    ax = fig.axes[0]
    H = img.shape[0]
    C = camera_from_parent(sc.initial, sc.target.centers)
    for i, c in enumerate(C):
        uv = (sc.camera.K @ c)[:2] / c[2]  # the centre projects inside the silhouette
        x, y = ax.transData.transform(uv)
        px = img[int(round(H - y)), int(round(x))]
        expect = 255 * (0.35 * np.array(to_rgb(plots.entity_color(i))) + 0.65)
        assert np.max(np.abs(px - expect)) < 12, (i, px, expect)


def test_baseline_violations_are_marked_in_red(solved, outputs):
    assert outputs.baseline.violations  # the scene's plain IBVS overlaps two spheres
    from matplotlib.colors import to_rgb

    red = 255 * np.array(to_rgb(plots.VIOLATION))

    def red_pixels(name):
        rgb = _pixels(solved["out"] / "figures" / f"{name}.png")
        return int(np.sum(np.max(np.abs(rgb - red), axis=2) < 40))

    assert red_pixels("image_baseline") > red_pixels("image_trajectories") + 1000


def test_scene_orthographic_views_draw_each_sphere_as_a_circle_of_its_radius(outputs):
    """Top, front and side views: equal scales, every sphere a disc of its radius around its
    centre's two coordinates (the orthographic image of a ball)."""
    from matplotlib.colors import to_rgb

    sc = outputs.scenario
    fig = plots.make_figure(outputs, "scene")
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].astype(float)
    H = img.shape[0]
    views = {ax.get_title(): ax for ax in fig.axes if ax.name != "3d"}
    assert sorted(views) == sorted(t for t, *_ in plots.ortho_views(sc))
    for title, (i, j), _, _ in plots.ortho_views(sc):
        ax = views[title]
        (x0, y0), (x1, y1) = ax.transData.transform([(0, 0), (1, 1)])
        assert np.isclose(abs(x1 - x0), abs(y1 - y0), rtol=1e-6)  # equal scales
        scale = abs(x1 - x0)
        for k, e in enumerate(sc.target.entities):
            x, y = ax.transData.transform((e.center[i], e.center[j]))
            inside = img[int(round(H - y)), int(round(x + 0.6 * e.radius * scale))]
            outside = img[int(round(H - y)), int(round(x + 1.25 * e.radius * scale))]
            disc = 255 * (0.5 * np.array(to_rgb(plots.entity_color(k))) + 0.5)
            assert np.max(np.abs(inside - disc)) < 12, (title, k, inside, disc)
            assert np.max(np.abs(outside - disc)) > 40, (title, k, outside)


def test_world_layout_puts_a_robot_base_z_up_and_never_mirrors():
    """The 3-D scene's vertical is the robot base's z (a mounted arm's up), else -y (the paper's
    frames); the drawn axes are a rotation of the world's (determinant +1), not a reflection."""
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    assert plots.world_layout(SimpleNamespace(robot=None)) == ((0, 2, 1), True)
    for rotvec in ([0, 0, 0], [np.pi / 2, 0, 0], [np.pi, 0, 0], [0, np.pi / 2, 0],
                   [0, -np.pi / 2, 0], [0.2, 0.1, 0.7]):
        R = Rotation.from_rotvec(rotvec).as_matrix()
        sc = SimpleNamespace(robot=SimpleNamespace(base=SimpleNamespace(R=R)))
        (a, b, u), down = plots.world_layout(sc)
        up = R[:, 2]
        assert u == int(np.argmax(np.abs(up))) and down == (up[u] < 0)
        drawn = np.eye(3)[[a, b, u]] * np.array([1, 1, -1 if down else 1])[:, None]
        assert np.isclose(np.linalg.det(drawn), 1.0)
        assert drawn[2] @ up > 0.5  # the drawn vertical points up
