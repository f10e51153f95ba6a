"""OUT/report.html: the solved scenario as one offline page to turn around and scrub (issue #19).

``write_report(OUT)`` reads the saved outputs alone (``plots.load_outputs``; plan.csv's r
columns, tracking.csv, baseline.csv) and writes one self-contained HTML file atomically:
plotly.js embedded, no network request. `vsplan solve` writes it after the figures (unless
``--no-report``), `vsplan report OUT` alone. Panels (docs/design.md §15): the 3-D world (up is
-y) with target, obstacles, planned / executed / baseline paths, frustums, violations; a time
slider and play button moving the camera along the executed path with its true image (exact
ellipses, points, reference, border margin) in sync; margins along w and t with the instant;
the summary of `vsplan solve` (``results.summary_rows``, the arm's verdict) and the files
beside it. A robot's joints panel goes into ``_sections``. Curves are thinned for display only
(``display_indices``); every check ran on the full data before.
"""

from __future__ import annotations

import html
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from . import features
from .camera import intrinsics_vector, pixel_from_normalized, pixel_function
from .constraints import box_vertices
from .geometry import Pose, camera_from_parent_arrays, parent_from_camera_arrays
from .plots import (ARM, KIND_ORDER, KIND_TITLES, VIOLATION, Outputs, frustum_corners,
                    _frustum_segments, _kind_unit, _MARGIN_KEYS, _track_pixels,
                    _violation_steps, _zoom_limits, arm_points, arm_poses, entity_color,
                    load_outputs)
from .results import summary_rows
from .scenario import write_bytes_atomic

REPORT_NAME = "report.html"
MAX_FRAMES = 300  # slider instants (the last step always among them)
MAX_PATH_POINTS = 1500  # per drawn curve
ELLIPSE_SAMPLES = 144  # boundary points per sphere image drawn by the page
FRUSTUMS_ALONG = 6
OBSTACLE = "rgb(115,115,115)"
PATH_STYLES = {  # run -> (trace name, line style)
    "plan": ("planned path", {"color": "black", "dash": "dash", "width": 4}),
    "tracking": ("executed path", {"color": "black", "width": 3}),
    "baseline": ("plain IBVS (baseline)", {"color": "rgb(128,128,128)", "dash": "dashdot",
                                           "width": 4}),
}
MISSING_PLOTLY = "plotly is not installed: pip install 'vsplan[report]' (or use --no-report)"


class ReportError(RuntimeError):
    """The report cannot be written (a missing optional package); the message is one line."""


def display_indices(n: int, limit: int, keep=(), series=()) -> np.ndarray:
    """Sorted indices into n samples thinned to about `limit` for drawing: evenly spaced, with
    the ends, `keep`, and each bucket's lowest and highest value of every array in `series`."""
    if n <= limit:
        return np.arange(n)
    buckets = np.array_split(np.arange(n), max(1, limit // (1 + 2 * len(series))))
    picks = {0, n - 1, *(int(k) for k in keep)}
    for b in buckets:
        picks.add(int(b[0]))
        for y in series:
            seg = np.where(np.isfinite(y[b]), y[b], np.nan)
            if np.any(np.isfinite(seg)):
                picks.update((int(b[np.nanargmin(seg)]), int(b[np.nanargmax(seg)])))
    return np.array(sorted(picks), dtype=int)


def _r(a, digits: int) -> list:
    """Rounded nested lists for the page (nan -> None)."""
    a = np.round(np.asarray(a, dtype=float), digits)
    if np.isfinite(a).all():
        return a.tolist()
    return [None if not math.isfinite(v) else v for v in a.ravel().tolist()] if a.ndim <= 1 \
        else [_r(x, digits) for x in a]


def _digits(span: float, rel: float = 1e-5) -> int:
    """Decimal digits that keep coordinates of a scene of size `span` to `rel` of it."""
    return max(0, int(math.ceil(-math.log10(max(span, 1e-12) * rel))))


# --- the 3-D world ---------------------------------------------------------------------------

def _sphere_mesh(center, radius: float, n: int = 12) -> tuple[np.ndarray, list]:
    """Vertices (k, 3) and triangles of a latitude/longitude sphere."""
    th, ph = np.meshgrid(np.linspace(0, np.pi, n + 1), np.linspace(0, 2 * np.pi, 2 * n,
                                                                   endpoint=False), indexing="ij")
    V = np.asarray(center, float) + radius * np.stack(
        [np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    m = 2 * n
    tri = []
    for i in range(n):
        for j in range(m):
            a, b, c, d = i * m + j, i * m + (j + 1) % m, (i + 1) * m + j, (i + 1) * m + (j + 1) % m
            tri += [(a, c, b), (b, c, d)]
    return V, tri


def _mesh(name: str, meta: dict, color: str, opacity: float, V: np.ndarray, tri, nd: int,
          **extra) -> dict:
    """A Mesh3d trace of vertices V (n, 3) and triangles (index triples), shown in the legend."""
    return {"type": "mesh3d", "name": name, "meta": meta, "color": color, "opacity": opacity,
            "showlegend": True, "hoverinfo": "name", "x": _r(V[:, 0], nd), "y": _r(V[:, 1], nd),
            "z": _r(V[:, 2], nd), "i": [t[0] for t in tri], "j": [t[1] for t in tri],
            "k": [t[2] for t in tri], **extra}


_BOX_TRIANGLES = [(0, 1, 3), (0, 3, 2), (4, 5, 7), (4, 7, 6), (0, 1, 5), (0, 5, 4), (2, 3, 7),
                  (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 3, 7), (1, 7, 5)]  # box_vertices order


def _lines(segments) -> tuple[list, list, list]:
    """x, y, z lists of line segments separated by None (one plotly line trace)."""
    xs, ys, zs = [], [], []
    for s in segments:
        for p in s:
            xs.append(float(p[0])); ys.append(float(p[1])); zs.append(float(p[2]))
        xs.append(None); ys.append(None); zs.append(None)
    return xs, ys, zs


def slider_run(o: Outputs):
    """The executed run the slider scrubs: the tracking, else the baseline (no plan), or None."""
    for run in (o.tracking, o.baseline):
        if run is not None and len(run.t):
            return run
    return None


def _paths(o: Outputs) -> dict:
    """run -> (n, 3) camera centres in the world (planned: estimated F° composed with plan)."""
    out = {}
    if o.plan_world is not None:
        out["plan"] = o.plan_world[1]
    for name in ("tracking", "baseline"):
        run = getattr(o, name)
        if run is not None and len(run.t):
            out[name] = run.tvec
    return out


def _scene_span(o: Outputs, paths: dict) -> float:
    sc = o.scenario
    pts = [sc.initial.t, sc.desired.t, *sc.target.centers, *(P for P in paths.values())]
    P = np.vstack([np.atleast_2d(p) for p in pts])
    return float(np.max(P.max(axis=0) - P.min(axis=0)))


def scene_traces(o: Outputs, paths: dict, size: float, nd: int) -> list[dict]:
    """The 3-D traces; meta.role: entity, obstacle, path (one each), and helpers."""
    sc = o.scenario
    tgt = sc.target
    traces = []
    for i, (lab, e) in enumerate(zip(tgt.labels, tgt.entities)):
        meta = {"role": "entity", "id": lab}
        if e.radius > 0:
            traces.append(_mesh(lab, meta, entity_color(i), 0.55,
                                *_sphere_mesh(e.center, e.radius), nd))
        else:
            traces.append({"type": "scatter3d", "name": lab, "meta": meta, "mode": "markers",
                           "x": [e.center[0]], "y": [e.center[1]], "z": [e.center[2]],
                           "marker": {"size": 5, "color": entity_color(i)}})
    counts: dict = {}
    for ob in sc.obstacles:
        word = "box" if ob.kind == "box" else "ball"
        lab = f"obstacle {word}[{counts.setdefault(word, 0)}]"  # the margins' names
        counts[word] += 1
        meta = {"role": "obstacle", "id": lab}
        if ob.kind == "box":
            V = box_vertices(ob.center, ob.size, ob.R)
            traces.append(_mesh(lab, meta, OBSTACLE, 0.25, V, _BOX_TRIANGLES, nd,
                                legendgroup=lab, flatshading=True))
            edges = [(V[a], V[b]) for a in range(8) for b in range(a + 1, 8)
                     if bin(a ^ b).count("1") == 1]
            x, y, z = _lines(edges)
            traces.append({"type": "scatter3d", "mode": "lines", "name": f"{lab} edges",
                           "meta": {"role": "edges"}, "legendgroup": lab, "showlegend": False,
                           "x": x, "y": y, "z": z, "hoverinfo": "skip",
                           "line": {"color": "rgb(70,70,70)", "width": 2}})
        else:
            traces.append(_mesh(lab, meta, OBSTACLE, 0.25, *_sphere_mesh(ob.center, ob.radius),
                                nd))
    for name, P in paths.items():
        label, line = PATH_STYLES[name]
        keep = display_indices(len(P), MAX_PATH_POINTS)
        traces.append({"type": "scatter3d", "mode": "lines", "name": label,
                       "meta": {"role": "path", "id": name}, "line": line,
                       "x": _r(P[keep, 0], nd), "y": _r(P[keep, 1], nd), "z": _r(P[keep, 2], nd),
                       "hovertemplate": f"{label}<br>x %{{x:.4g}}, y %{{y:.4g}}, z %{{z:.4g}}"
                       "<extra></extra>"})
    fr = [s for pose in (sc.initial, sc.desired) for s in _frustum_segments(o, pose, size)]
    traces.append({"type": "scatter3d", "mode": "lines", "name": "camera at F°, F*",
                   "meta": {"role": "frustum"}, "hoverinfo": "skip",
                   "line": {"color": "black", "width": 4}, **dict(zip("xyz", _lines(fr)))})
    labels = [sc.initial.t - 1.2 * size * sc.initial.R[:, 1],
              sc.desired.t - 1.2 * size * sc.desired.R[:, 1]]  # above the camera (y is down)
    traces.append({"type": "scatter3d", "mode": "text", "text": ["F°", "F*"], "showlegend": False,
                   "meta": {"role": "label"}, "hoverinfo": "skip",
                   "textfont": {"size": 16, "color": "black"},
                   **{c: [float(p[j]) for p in labels] for j, c in enumerate("xyz")}})
    run = slider_run(o)
    if run is not None and len(run.t) > 1:
        P = paths[run.name]
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
        segs = []
        for a in np.linspace(0.0, arc[-1], FRUSTUMS_ALONG + 2)[1:-1]:
            k = min(int(np.searchsorted(arc, a)), len(P) - 1)
            segs += _frustum_segments(o, Pose(run.R[k], run.tvec[k]), 0.7 * size)
        traces.append({"type": "scatter3d", "mode": "lines", "name": "camera along the path",
                       "meta": {"role": "frustum"}, "hoverinfo": "skip",
                       "line": {"color": "rgb(140,140,140)", "width": 2},
                       **dict(zip("xyz", _lines(segs)))})
    # violations: a red 3-D cross at the camera centre where each is worst (line segments:
    # WebGL marker symbols other than circles are font glyphs, missing without the font)
    segs, texts = [], []
    for name in ("tracking", "baseline"):
        run = getattr(o, name)
        if run is not None and len(run.t):
            for v, k in _violation_steps(o, run):
                c = run.tvec[k]
                segs += [(c - 0.25 * size * a, c + 0.25 * size * a) for a in np.eye(3)]
                texts += 3 * [f"{'execution' if name == 'tracking' else 'baseline'}: "
                              f"{v['constraint']} {v['worst_margin']:.3g} at t = "
                              f"{v['worst_time_s']:.2f} s"]
    if segs:
        x, y, z = _lines(segs)
        traces.append({"type": "scatter3d", "mode": "lines", "name": "violation (worst)",
                       "meta": {"role": "violation"}, "x": x, "y": y, "z": z,
                       "text": [t for t in texts for _ in range(3)],
                       "hovertemplate": "%{text}<extra></extra>",
                       "line": {"color": VIOLATION, "width": 6}})
    arms = arm_poses(o)
    if arms:  # the arm at a few instants (faint), and at the slider's instant (role arm)
        from .plots import arm_label

        x, y, z = _lines([A for _, A in arms])
        traces.append({"type": "scatter3d", "mode": "lines+markers", "name": arm_label(o, arms),
                       "meta": {"role": "arm-poses"}, "hoverinfo": "skip", "x": x, "y": y,
                       "z": z, "opacity": 0.35, "line": {"color": ARM, "width": 5},
                       "marker": {"size": 2, "color": ARM}})
        if run is not None and run.name in o.joints:
            A = arm_points(sc.robot, o.joints[run.name][1][0])
            traces.append({"type": "scatter3d", "mode": "lines+markers", "name": "arm at t",
                           "meta": {"role": "arm"}, "x": _r(A[:, 0], nd), "y": _r(A[:, 1], nd),
                           "z": _r(A[:, 2], nd), "line": {"color": ARM, "width": 8},
                           "marker": {"size": 3, "color": ARM},
                           "hovertemplate": "arm<br>x %{x:.4g}, y %{y:.4g}, z %{z:.4g}"
                           "<extra></extra>"})
    if run is not None:
        traces.append({"type": "scatter3d", "mode": "lines", "name": "camera at t",
                       "meta": {"role": "camera-frustum"}, "showlegend": False,
                       "hoverinfo": "skip", "line": {"color": "rgb(214,39,40)", "width": 5},
                       "x": [], "y": [], "z": []})
        t0 = run.tvec[0]
        traces.append({"type": "scatter3d", "mode": "markers", "name": "camera at t",
                       "meta": {"role": "camera"}, "x": [t0[0]], "y": [t0[1]], "z": [t0[2]],
                       "marker": {"size": 5, "color": "rgb(214,39,40)"},
                       "hovertemplate": "camera<br>x %{x:.6g}, y %{y:.6g}, z %{z:.6g}"
                       "<extra></extra>"})
    return traces


def _views(sc) -> dict:
    """Plotly scene cameras: the default 3-D view and the three orthographic ones, with the
    world's vertical up (plots.world_layout: a robot's base z, else -y of the paper's frames)."""
    from .plots import world_layout

    (a, b, u), down = world_layout(sc)
    e = np.eye(3)
    up = -e[u] if down else e[u]

    def cam(eye, upv, kind):
        return {"eye": {k: float(v) + 0.0 for k, v in zip("xyz", eye)},
                "up": {k: float(v) + 0.0 for k, v in zip("xyz", upv)},
                "projection": {"type": kind}}

    return {
        "3-D": cam(-1.5 * e[a] - 1.3 * e[b] + 1.1 * up, up, "perspective"),
        f"top (along {'xyz'[u]})": cam(2.5 * up + 0.001 * e[b], e[b], "orthographic"),
        f"front (along {'xyz'[b]})": cam(-2.5 * e[b], up, "orthographic"),
        f"side (along {'xyz'[a]})": cam(2.5 * e[a], up, "orthographic"),
    }


def scene_figure(o: Outputs, paths: dict | None = None) -> dict:
    """The 3-D figure (plotly data and layout; world coordinates, o.units) with view buttons."""
    from .plots import world_layout

    paths = paths if paths is not None else _paths(o)
    span = _scene_span(o, paths)
    nd = _digits(span)
    u = o.units
    views = _views(o.scenario)
    down = dict.fromkeys("xyz", "")
    (_, _, vertical), is_down = world_layout(o.scenario)
    down["xyz"[vertical]] = ", down" if is_down else ""
    buttons = [{"label": name, "method": "relayout", "args": [{"scene.camera": cam}]}
               for name, cam in views.items()]
    layout = {
        "title": {"text": f"{o.scenario.name}: world frame ({u}); drag to turn, scroll to zoom",
                  "font": {"size": 14}},
        "margin": {"l": 0, "r": 0, "t": 40, "b": 0},
        "legend": {"x": 0.0, "y": 0.5, "yanchor": "middle", "font": {"size": 11}},
        "scene": {"aspectmode": "data", "camera": views["3-D"], "domain": {"x": [0.2, 1.0]},
                  **{f"{k}axis": {"title": {"text": f"{k} ({u}{down[k]})"}} for k in "xyz"}},
        "updatemenus": [{"type": "buttons", "direction": "right", "x": 1.0, "xanchor": "right",
                         "y": 1.0, "yanchor": "top", "buttons": buttons, "pad": {"r": 4},
                         "font": {"size": 11}}],
    }
    return {"data": scene_traces(o, paths, 0.07 * span, nd), "layout": layout}


# --- the camera's image ------------------------------------------------------------------------

def _images(o: Outputs, R: np.ndarray, t: np.ndarray) -> list[list]:
    """Per camera pose (R (k, 3, 3), t (k, 3), world), per entity: the true image (true K) as
    [cu, cv, l11, l21, l22] for a sphere (its image is c + L (cos, sin), L L^T = 4 N lower
    triangular: docs/math.md §1), [u, v] for a point, None behind the camera. One vectorised
    call of the image model for all poses."""
    sc = o.scenario
    tgt = sc.target
    K = sc.camera.K
    R, t = np.asarray(R, float).reshape(-1, 3, 3), np.asarray(t, float).reshape(-1, 3)
    C = camera_from_parent_arrays(R, t, tgt.centers)  # (k, n, 3)
    radii = np.array([e.radius for e in tgt.entities])
    out = [[None] * len(radii) for _ in range(len(t))]
    ball = (radii > 0)[None, :] & (C[..., 2] > radii[None, :])
    ks, es = np.nonzero(ball)
    if len(ks):
        E = np.array(features.function("sphere_ellipse")(C[ks, es].T, radii[es][None, :]))
        P = np.array(pixel_function(5)(intrinsics_vector(K), E)).T  # [u, v, N20, N11, N02]
        l11 = np.sqrt(4 * P[:, 2])
        l21 = 4 * P[:, 3] / l11
        l22 = np.sqrt(4 * P[:, 4] - l21 ** 2)
        for k, e, row in zip(ks, es, np.column_stack([P[:, :2], l11, l21, l22])):
            out[k][e] = [round(float(v), 4) for v in row]
    point = (radii == 0)[None, :] & (C[..., 2] > 0)
    ks, es = np.nonzero(point)
    if len(ks):
        uv = pixel_from_normalized(K, C[ks, es, :2] / C[ks, es, 2:3])
        for k, e, row in zip(ks, es, uv):
            out[k][e] = [round(float(v), 4) for v in row]
    return out


def _boundary(e: list, n: int = ELLIPSE_SAMPLES) -> tuple[list, list]:
    th = np.linspace(0.0, 2 * np.pi, n + 1)
    return (_r(e[0] + e[2] * np.cos(th), 3),
            _r(e[1] + e[3] * np.cos(th) + e[4] * np.sin(th), 3))


def image_figure(o: Outputs) -> dict:
    """Traces of the image panel (meta.role image-entity in entity order, reference)."""
    sc = o.scenario
    tgt = sc.target
    W, H = sc.camera.width, sc.camera.height
    m = sc.planner.margins.image_px
    traces = []
    if o.plan_features is not None:
        UV = _track_pixels(o, o.plan_features)
        for i in range(UV.shape[1]):
            traces.append({"type": "scatter", "mode": "lines", "name": "planned (model)",
                           "legendgroup": "planned", "showlegend": i == 0,
                           "meta": {"role": "planned-track"}, "hoverinfo": "skip",
                           "x": _r(UV[:, i, 0], 2), "y": _r(UV[:, i, 1], 2),
                           "line": {"color": entity_color(i), "dash": "dash", "width": 1}})
    run = slider_run(o)
    start = Pose(run.R[0], run.tvec[0]) if run else sc.initial
    goal, start = _images(o, [sc.desired.R, start.R], [sc.desired.t, start.t])
    gx, gy = [], []
    for e, ent in zip(goal, tgt.entities):
        if e is not None:
            x, y = _boundary(e, 72) if ent.radius > 0 else ([e[0]], [e[1]])
            gx += x + [None]; gy += y + [None]
    traces.append({"type": "scatter", "mode": "lines+markers", "name": "view at F*",
                   "meta": {"role": "goal"}, "hoverinfo": "skip", "x": gx, "y": gy,
                   "line": {"color": "rgb(120,120,120)", "dash": "dot", "width": 1},
                   "marker": {"size": 3, "color": "rgb(120,120,120)"}})
    for i, (lab, e, ent) in enumerate(zip(tgt.labels, start, tgt.entities)):
        meta = {"role": "image-entity", "id": lab}
        if ent.radius > 0:
            x, y = _boundary(e) if e is not None else ([], [])
            traces.append({"type": "scatter", "mode": "lines", "fill": "toself", "name": lab,
                           "meta": meta, "x": x, "y": y, "opacity": 0.6,
                           "line": {"color": entity_color(i), "width": 2},
                           "hovertemplate": f"{lab}<extra></extra>"})
        else:
            x, y = ([e[0]], [e[1]]) if e is not None else ([], [])
            traces.append({"type": "scatter", "mode": "markers", "name": lab, "meta": meta,
                           "x": x, "y": y, "marker": {"size": 9, "color": entity_color(i)},
                           "hovertemplate": f"{lab} u %{{x:.1f}}, v %{{y:.1f}}<extra></extra>"})
    if run is not None:
        ref = _track_pixels(o, run.s_ref[:1])[0]
        what = "planned" if run.name == "tracking" else "s*"
        traces.append({"type": "scatter", "mode": "markers", "name": f"reference ({what})",
                       "meta": {"role": "reference"}, "x": _r(ref[:, 0], 2),
                       "y": _r(ref[:, 1], 2),
                       "marker": {"symbol": "x-thin", "size": 12, "line": {"width": 2},
                                  "color": [entity_color(i) for i in range(len(ref))]},
                       "hovertemplate": "reference u %{x:.1f}, v %{y:.1f}<extra></extra>"})
    shapes = [{"type": "rect", "x0": 0, "y0": 0, "x1": W, "y1": H,
               "line": {"color": "black", "width": 1.5}}]
    if m > 0:
        shapes.append({"type": "rect", "x0": m, "y0": m, "x1": W - m, "y1": H - m,
                       "line": {"color": VIOLATION, "width": 1, "dash": "dot"}})
        traces.append({"type": "scatter", "mode": "lines", "name": f"border margin {m:g} px",
                       "meta": {"role": "legend-only"}, "x": [None], "y": [None],
                       "line": {"color": VIOLATION, "width": 1, "dash": "dot"}})
    pad = 0.05
    layout = {
        "title": {"text": "true camera view (true K)", "font": {"size": 13}, "y": 0.99,
                  "yanchor": "top"},
        "margin": {"l": 50, "r": 10, "t": 90, "b": 10},
        "xaxis": {"range": [-pad * W, (1 + pad) * W], "side": "top", "title": {"text": "u (px)"},
                  "constrain": "domain", "zeroline": False},
        "yaxis": {"range": [(1 + pad) * H, -pad * H], "title": {"text": "v (px)"},
                  "scaleanchor": "x", "scaleratio": 1, "zeroline": False},
        "shapes": shapes,
        "legend": {"orientation": "h", "y": -0.02, "yanchor": "top", "font": {"size": 11}},
        "plot_bgcolor": "white",
    }
    return {"data": traces, "layout": layout}


# --- the instants of the slider ----------------------------------------------------------

def frames(o: Outputs, paths: dict | None = None) -> dict | None:
    """The slider's instants (steps of ``slider_run``): camera centre (exact, as in the CSV),
    frustum corners, the image of every entity, the reference (px)."""
    run = slider_run(o)
    if run is None:
        return None
    keep = display_indices(len(run.t), MAX_FRAMES, keep=[k for _, k in _violation_steps(o, run)])
    paths = paths if paths is not None else _paths(o)
    span = _scene_span(o, paths)
    nd = _digits(span)
    R, t = run.R[keep], run.tvec[keep]
    # the frustum's far corners at every instant (as _frustum_segments)
    corners = parent_from_camera_arrays(R, t, frustum_corners(o, 0.07 * span))
    w = run.w[keep]
    out = {"run": run.name, "t": run.t[keep].tolist(),
           "w": [float(v) if np.isfinite(v) else None for v in w],
           "phase": [run.phase[k] for k in keep],
           "cam": t.tolist(),  # full precision: the checked value
           "corners": _r(corners.reshape(len(keep), -1), nd),
           "image": _images(o, R, t), "ref": _r(_track_pixels(o, run.s_ref[keep]), 2)}
    if o.scenario.robot is not None and run.name in o.joints:  # the arm at each instant
        Q = o.joints[run.name][1]
        out["arm"] = [_r(arm_points(o.scenario.robot, Q[k]).T, nd) for k in keep]
    return out


# --- margins ----------------------------------------------------------------------------------

def _binding(section: dict | None, kind: str) -> str:
    """'occlusion sphere[0]/sphere[1]': the row of that kind with the smallest margin."""
    rows = {n: v for n, v in ((section or {}).get("margins") or {}).items()
            if n.split(" ", 1)[0] == kind and v is not None}
    return min(rows, key=rows.get) if rows else ""


def margins_figure(o: Outputs) -> dict:
    """Margins by kind (rows) along w for the plan and along t for execution and baseline
    (columns), the required margin dashed red, violations as red x, the instant as a line."""
    cols = []  # (column name, x, {kind: y}, result.json section, x title)
    if o.plan_margins is not None:
        names, kinds, required, M = o.plan_margins
        by = {k: np.min(M[[i for i, kk in enumerate(kinds) if kk == k]], axis=0)
              for k in dict.fromkeys(kinds)}
        cols.append(("plan", o.plan_w, by, o.result.get("plan"), "path parameter w"))
    for name in ("tracking", "baseline"):
        run = getattr(o, name)
        if run is not None and len(run.t):
            cols.append((name, run.t, run.margins, o.result.get(name), "t (s)"))
    present = {k for c in cols for k in c[2]}
    kinds = [k for k in KIND_ORDER if k in present] + sorted(present - set(KIND_ORDER))
    titles = {"plan": "plan (planning model) along w", "tracking": "execution (true scene)",
              "baseline": "plain IBVS baseline (true scene)"}
    nr, nc = max(1, len(kinds)), max(1, len(cols))
    traces, shapes, annotations = [], [], []
    layout = {"margin": {"l": 60, "r": 10, "t": 50, "b": 40}, "showlegend": False,
              "height": 170 * nr + 90, "plot_bgcolor": "white",
              "title": {"text": "margins (smallest of each kind; dashed red: required, red x: "
                        "violation; red line: the instant; axes cut far above the required "
                        "margin: double-click a panel for all)", "font": {"size": 13}}}
    gap_x, gap_y = 0.06, 0.35 / nr
    for c, (cname, x, by, section, xtitle) in enumerate(cols):
        x0 = c / nc + (gap_x / 2 if c else 0)
        x1 = (c + 1) / nc - (gap_x / 2 if c < nc - 1 else 0)
        violations = list((section or {}).get("violations") or []) if cname != "plan" else []
        for r, kind in enumerate(kinds):
            n = r * nc + c + 1
            ax = "" if n == 1 else str(n)
            y1 = 1 - r / nr - (gap_y / 2 if r else 0)
            y0 = 1 - (r + 1) / nr + (gap_y / 2 if r < nr - 1 else 0)
            unit = _kind_unit(o, kind)
            layout[f"xaxis{ax}"] = {"domain": [x0, x1], "anchor": f"y{ax}",
                                    "showgrid": True, "gridcolor": "rgb(230,230,230)",
                                    "zeroline": False, "range": [float(x[0]), float(x[-1])],
                                    **({"title": {"text": xtitle}} if r == nr - 1 else {})}
            layout[f"yaxis{ax}"] = {"domain": [y0, y1], "anchor": f"x{ax}",
                                    "gridcolor": "rgb(230,230,230)", "zeroline": True,
                                    "zerolinecolor": "black",
                                    **({"title": {"text": f"{kind} ({unit})",
                                                  "font": {"size": 11}}} if c == 0 else {})}
            y = by.get(kind)
            key = _MARGIN_KEYS.get(kind)
            req = float(getattr(o.scenario.planner.margins, key)) if key else 0.0
            if y is not None:
                keep = display_indices(len(x), MAX_PATH_POINTS, series=[y])
                low = float(np.nanmin(y)) if np.any(np.isfinite(y)) else math.nan
                if math.isfinite(low):  # the static figures' zoom: 0, required, the dips
                    b, t, _ = _zoom_limits(low, float(np.nanmax(y)), [low], req)
                    layout[f"yaxis{ax}"]["range"] = [b, t]
                bind = _binding(section, kind)
                traces.append({"type": "scatter", "mode": "lines", "xaxis": f"x{ax}",
                               "yaxis": f"y{ax}", "name": f"{cname} {kind}",
                               "meta": {"role": "margin", "column": cname, "kind": kind},
                               "x": _r(x[keep], 5), "y": _r(y[keep], 5),
                               "line": {"color": "black", "width": 1.5},
                               "hovertemplate": f"{KIND_TITLES.get(kind, kind)}: %{{y:.4g}} "
                               f"{unit}<br>{'w' if cname == 'plan' else 't'} = %{{x:.3f}}"
                               "<extra></extra>"})
                annotations.append({"xref": f"x{ax} domain", "yref": f"y{ax} domain", "x": 0.01,
                                    "y": 0.98, "xanchor": "left", "yanchor": "top",
                                    "showarrow": False, "font": {"size": 10},
                                    "bgcolor": "rgba(255,255,255,0.8)",
                                    "text": html.escape(f"min {low:.3g} {unit}"
                                                        + (f": {bind}" if bind else ""))})
            if req > 0:
                shapes.append({"type": "line", "xref": f"x{ax} domain", "yref": f"y{ax}",
                               "x0": 0, "x1": 1, "y0": req, "y1": req,
                               "line": {"color": VIOLATION, "dash": "dash", "width": 1}})
            vs = [v for v in violations if v.get("kind") == kind]
            if vs:
                traces.append({"type": "scatter", "mode": "markers", "xaxis": f"x{ax}",
                               "yaxis": f"y{ax}", "name": "violation",
                               "meta": {"role": "violation"},
                               "x": [v["worst_time_s"] for v in vs],
                               "y": [v["worst_margin"] for v in vs],
                               "text": [v["constraint"] for v in vs],
                               "hovertemplate": "%{text}: %{y:.3g} at t = %{x:.2f} s"
                               "<extra></extra>",
                               "marker": {"symbol": "x", "size": 10, "color": VIOLATION}})
            shapes.append({"type": "line", "xref": f"x{ax}", "yref": f"y{ax} domain",
                           "x0": float(x[0]), "x1": float(x[0]), "y0": 0, "y1": 1,
                           "name": f"instant {cname}",
                           "line": {"color": VIOLATION, "width": 1.5}})
        annotations.append({"xref": "paper", "yref": "paper", "x": (x0 + x1) / 2, "y": 1.0,
                            "yanchor": "bottom", "showarrow": False, "font": {"size": 12},
                            "text": f"<b>{titles[cname]}</b>"})
    layout["shapes"], layout["annotations"] = shapes, annotations
    return {"data": traces, "layout": layout}


# --- joints ------------------------------------------------------------------------------------

JOINT_STYLES = {"plan": ("planned", {"color": "black", "dash": "dash", "width": 1.5}),
                "tracking": ("executed", {"color": "black", "width": 1.5}),
                "baseline": ("plain IBVS", {"color": "rgb(128,128,128)", "dash": "dashdot",
                                            "width": 1.5})}


def joints_figure(o: Outputs) -> dict | None:
    """Joint positions over t against their limits, one panel per joint (two columns): the
    plan at the servo's timing, execution and baseline; URDF limits red, less joint_margin
    dashed, protective stops as red x, the instant as a red line; None without joints."""
    if not o.joints or o.scenario.robot is None:
        return None
    from .arm import kinematics
    from .plots import joint_curves, joint_range

    spec = o.scenario.robot
    robot = kinematics(spec)
    curves = joint_curves(o)[0]
    n, nc = robot.n, 2
    nr = (n + nc - 1) // nc
    traces, shapes = [], []
    layout = {"margin": {"l": 60, "r": 10, "t": 50, "b": 40}, "height": 160 * nr + 90,
              "plot_bgcolor": "white",
              "legend": {"orientation": "h", "x": 1, "xanchor": "right", "y": 1.0,
                         "yanchor": "bottom"},
              "title": {"text": f"{html.escape(robot.name)} joints (rad) against their limits "
                        "(red: URDF limit, dashed: less joint_margin, x: protective stop; "
                        "plan at the servo's timing w(t))", "font": {"size": 13}}}
    gap_x, gap_y = 0.06, 0.4 / nr
    for i in range(n):
        r, c = divmod(i, nc)
        ax = "" if i == 0 else str(i + 1)
        x0, x1 = c / nc + (gap_x / 2 if c else 0), (c + 1) / nc - (gap_x / 2 if c < nc - 1 else 0)
        y1 = 1 - r / nr - (gap_y / 2 if r else 0)
        y0 = 1 - (r + 1) / nr + (gap_y / 2 if r < nr - 1 else 0)
        layout[f"xaxis{ax}"] = {"domain": [x0, x1], "anchor": f"y{ax}",
                                **({"matches": "x"} if i else {}), "zeroline": False,
                                "gridcolor": "rgb(230,230,230)",
                                **({"title": {"text": "t (s)"}} if i + nc >= n else {})}
        q = np.concatenate([Q[:, i] for _, _, Q in curves])
        q = q[np.isfinite(q)]
        layout[f"yaxis{ax}"] = {"domain": [y0, y1], "anchor": f"x{ax}", "zeroline": False,
                                "gridcolor": "rgb(230,230,230)",
                                "title": {"text": f"q{i + 1}", "font": {"size": 11}},
                                **({"range": list(joint_range(q, robot.lower[i], robot.upper[i],
                                                              spec.joint_margin))}
                                   if q.size else {})}
        for run, t, Q in curves:
            name, line = JOINT_STYLES[run]
            keep = display_indices(len(t), MAX_PATH_POINTS, series=[Q[:, i]])
            traces.append({"type": "scatter", "mode": "lines", "xaxis": f"x{ax}",
                           "yaxis": f"y{ax}", "name": name, "legendgroup": run,
                           "showlegend": i == 0, "line": line,
                           "meta": {"role": "joint", "run": run, "joint": i},
                           "x": _r(t[keep], 5), "y": _r(Q[keep, i], 6),
                           "hovertemplate": f"q{i + 1} ({html.escape(robot.joints[i])}): "
                           "%{y:.4f} rad<br>t = %{x:.2f} s<extra>" + name + "</extra>"})
        for v, dash in ((robot.lower[i], "solid"), (robot.upper[i], "solid"),
                        (robot.lower[i] + spec.joint_margin, "dash"),
                        (robot.upper[i] - spec.joint_margin, "dash")):
            if math.isfinite(v):
                shapes.append({"type": "line", "xref": f"x{ax} domain", "yref": f"y{ax}",
                               "x0": 0, "x1": 1, "y0": v, "y1": v, "name": f"limit q{i + 1}",
                               "line": {"color": VIOLATION, "dash": dash, "width": 1}})
        for run in ("tracking", "baseline"):
            st = (((o.result.get(run) or {}).get("arm") or {}).get("stop") or {})
            if st.get("index") == i:
                traces.append({"type": "scatter", "mode": "markers", "xaxis": f"x{ax}",
                               "yaxis": f"y{ax}", "name": "protective stop",
                               "showlegend": False, "meta": {"role": "joint-stop", "run": run},
                               "x": [st["time_s"]], "y": [st["q"]], "text": [st["message"]],
                               "hovertemplate": "%{text}<extra></extra>",
                               "marker": {"symbol": "x", "size": 11, "color": VIOLATION}})
        shapes.append({"type": "line", "xref": f"x{ax}", "yref": f"y{ax} domain", "x0": 0,
                       "x1": 0, "y0": 0, "y1": 1, "name": "instant joints",
                       "line": {"color": VIOLATION, "width": 1.5}})
    layout["shapes"] = shapes
    return {"data": traces, "layout": layout}


# --- the page ----------------------------------------------------------------------------------

def _summary_html(o: Outputs) -> str:
    head, rows, notes = summary_rows(o.result)
    status = o.result.get("status", "")
    cls = "ok" if status == "success" else "bad"
    out = [f'<p class="{cls}">{html.escape(head[0])}</p>']
    out += [f"<p>{html.escape(h)}</p>" for h in head[1:]]
    out.append('<table class="summary"><thead><tr>'
               + "".join(f"<th>{html.escape(c)}</th>" for c in rows[0]) + "</tr></thead><tbody>")
    for r in rows[1:]:  # a negative margin in red
        cells = "".join(f'<td class="{"neg" if c.startswith("-") and c != "-" else ""}">'
                        f"{html.escape(c)}</td>" for c in r[1:])
        out.append(f"<tr><th>{html.escape(r[0])}</th>{cells}</tr>")
    out.append("</tbody></table>")
    robot = o.result.get("robot")
    if robot:  # the arm's verdict on the plan (a joints-along-w panel needs q(w) saved)
        from .arm import verdict_line

        out.append(f'<p class="{"ok" if robot.get("satisfied") else "bad"}">robot '
                   f"{html.escape(verdict_line(robot))}</p>")
    if notes:  # violations in red
        out.append("<ul>" + "".join(f'<li class="{"bad" if " violation: " in n else ""}">'
                                    f"{html.escape(n)}</li>" for n in notes) + "</ul>")
    files = list(o.result.get("files") or [])
    links = [f'<a href="{html.escape(f)}">{html.escape(f)}</a>' for f in files]
    if (Path(o.out_dir) / "figures").is_dir():
        links.append('<a href="figures/">figures/</a>')
    out.append("<p>files: " + " · ".join(links) + "</p>")
    return "\n".join(out)


def _intrinsics_html(o: Outputs) -> str:
    """The intrinsics table: K_estimated, the K the job believed (refined or not), its std and
    the true K with the error (px); '' when the job made no estimate."""
    from .estimation import intrinsics_line
    from .intrinsics import NAMES

    est = o.result.get("estimation") or {}
    if not est.get("K"):
        return ""
    info = est.get("intrinsics") or {}
    at = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}
    cam = o.scenario.camera  # its K_estimated is the believed K already (load_outputs)
    given = o.result["scenario"]["data"]["camera"]["K_estimated"]
    cols = {"K_estimated": [float(given[i][j]) for i, j in at.values()],
            "believed": [float(est["K"][i][j]) for i, j in at.values()]}
    if info.get("refined") and isinstance(info.get("std_px"), dict):
        cols["std"] = [float(info["std_px"].get(n, math.nan)) for n in NAMES]
    if o.scenario.has_truth:
        cols["true K"] = [float(cam.K[i][j]) for i, j in at.values()]
        cols["error"] = [b - t for b, t in zip(cols["believed"], cols["true K"])]
    head = "".join(f"<th>{html.escape(c)} (px)</th>" for c in cols)
    body = "".join(f"<tr><th>{n}</th>" + "".join(f"<td>{v[k]:.2f}</td>" for v in cols.values())
                   + "</tr>" for k, n in enumerate(at))
    return (f"<p>{html.escape(intrinsics_line(info))}</p>"
            f'<table class="summary"><thead><tr><th></th>{head}</tr></thead>'
            f"<tbody>{body}</tbody></table>")


_CSS = """
body { font-family: system-ui, sans-serif; margin: 12px 18px; color: #222; }
h1 { font-size: 20px; margin: 4px 0; }
.ok { color: #1a7f37; font-weight: 600; } .bad { color: #d62728; font-weight: 600; }
#views { display: flex; flex-wrap: wrap; gap: 8px; }
#vsplan-scene { flex: 3 1 620px; height: 620px; border: 1px solid #ddd; }
#vsplan-image { flex: 2 1 420px; height: 620px; border: 1px solid #ddd; }
#controls { display: flex; align-items: center; gap: 12px; margin: 8px 0; }
#vsplan-slider { flex: 1; }
#vsplan-time { font-family: ui-monospace, monospace; min-width: 23em; }
table.summary { border-collapse: collapse; font-size: 14px; }
table.summary th, table.summary td { border: 1px solid #ccc; padding: 3px 10px; text-align: right; }
table.summary th:first-child { text-align: left; }
td.neg { color: #d62728; font-weight: 600; }
"""

_JS = r"""
(function () {
  const D = JSON.parse(document.getElementById('vsplan-data').textContent);
  const cfg = {displaylogo: false, responsive: true};
  const gs = document.getElementById('vsplan-scene');
  const gi = document.getElementById('vsplan-image');
  const gm = document.getElementById('vsplan-margins');
  const gj = document.getElementById('vsplan-joints');
  const F = D.frames;
  const roles = (gd, role) => gd.data.map((t, i) => [t, i])
      .filter(([t]) => t.meta && t.meta.role === role).map(([, i]) => i);
  function boundary(e) {
    const xs = [], ys = [], n = D.ellipse_samples;
    for (let j = 0; j <= n; j++) {
      const a = 2 * Math.PI * j / n, c = Math.cos(a), s = Math.sin(a);
      xs.push(e[0] + e[2] * c); ys.push(e[1] + e[3] * c + e[4] * s);
    }
    return [xs, ys];
  }
  function show(k) {
    const cam = F.cam[k], q = F.corners[k];
    const X = [], Y = [], Z = [];
    for (let c = 0; c < 4; c++) {  // centre to each corner, then around the corners
      X.push(cam[0], q[3 * c], null); Y.push(cam[1], q[3 * c + 1], null);
      Z.push(cam[2], q[3 * c + 2], null);
    }
    for (let c = 0; c <= 4; c++) {
      const j = 3 * (c % 4);
      X.push(q[j]); Y.push(q[j + 1]); Z.push(q[j + 2]);
    }
    Plotly.restyle(gs, {x: [[cam[0]], X], y: [[cam[1]], Y], z: [[cam[2]], Z]},
                   [roles(gs, 'camera')[0], roles(gs, 'camera-frustum')[0]]);
    if (F.arm) {
      const A = F.arm[k];
      Plotly.restyle(gs, {x: [A[0]], y: [A[1]], z: [A[2]]}, roles(gs, 'arm'));
    }
    const xs = [], ys = [];
    F.image[k].forEach((e, i) => {
      if (e === null) { xs.push([]); ys.push([]); }
      else if (D.radii[i] > 0) { const b = boundary(e); xs.push(b[0]); ys.push(b[1]); }
      else { xs.push([e[0]]); ys.push([e[1]]); }
    });
    const ref = F.ref[k];
    Plotly.restyle(gi, {x: xs.concat([ref.map(p => p[0])]), y: ys.concat([ref.map(p => p[1])])},
                   roles(gi, 'image-entity').concat(roles(gi, 'reference')));
    const w = F.w[k], t = F.t[k];
    Plotly.relayout(gi, {'title.text': 'true camera view at t = ' + t.toFixed(2) + ' s ('
                         + F.phase[k] + ')'});
    const mu = {};
    (gm.layout.shapes || []).forEach((s, i) => {
      if (!s.name || !s.name.startsWith('instant ')) return;
      const col = s.name.slice(8);
      let x = col === 'plan' ? w : (col === 'baseline' ? Math.min(t, D.baseline_end) : t);
      if (x === null) x = col === 'plan' ? 1 : t;
      mu['shapes[' + i + '].x0'] = x; mu['shapes[' + i + '].x1'] = x;
    });
    Plotly.relayout(gm, mu);
    if (gj) {  // the joints panel: the instant at t
      const mj = {};
      (gj.layout.shapes || []).forEach((s, i) => {
        if (s.name === 'instant joints') { mj['shapes[' + i + '].x0'] = t; mj['shapes[' + i + '].x1'] = t; }
      });
      Plotly.relayout(gj, mj);
    }
    document.getElementById('vsplan-time').textContent = (F.run === 'baseline' ? 'plain IBVS: '
        : '') + 't = ' + t.toFixed(2) + ' s, w = '
        + (w === null ? '-' : w.toFixed(3)) + ', ' + F.phase[k]
        + ' (step ' + (k + 1) + '/' + F.t.length + ')';
  }
  Promise.all([Plotly.newPlot(gs, D.scene.data, D.scene.layout, cfg),
               Plotly.newPlot(gi, D.image.data, D.image.layout, cfg),
               Plotly.newPlot(gm, D.margins.data, D.margins.layout, cfg)].concat(
                 gj ? [Plotly.newPlot(gj, D.joints.data, D.joints.layout, cfg)] : [])).then(() => {
    const slider = document.getElementById('vsplan-slider');
    const play = document.getElementById('vsplan-play');
    if (!F) {
      document.getElementById('controls').style.display = 'none';
      window.vsplanReady = true;
      return;
    }
    slider.max = F.t.length - 1;
    let timer = null;
    slider.addEventListener('input', () => show(+slider.value));
    play.addEventListener('click', () => {
      if (timer) { clearInterval(timer); timer = null; play.textContent = '\u25B6 play'; return; }
      if (+slider.value >= F.t.length - 1) slider.value = 0;
      play.textContent = '\u275A\u275A pause';
      timer = setInterval(() => {
        const k = +slider.value + 1;
        if (k >= F.t.length) {
          clearInterval(timer); timer = null; play.textContent = '\u25B6 play';
          return;
        }
        slider.value = k; show(k);
      }, 60);
    });
    show(0);
    window.vsplanReady = true;
  });
})();
"""


def _plotly_js() -> bytes:
    """plotly.js of the installed plotly (UTF-8): its bundle file, read without importing
    plotly (the package import costs more than the read), else plotly.offline.get_plotlyjs."""
    from importlib.util import find_spec

    spec = find_spec("plotly")
    if spec is None:
        raise ReportError(MISSING_PLOTLY)
    for folder in spec.submodule_search_locations or ():
        bundle = Path(folder) / "package_data" / "plotly.min.js"
        if bundle.is_file():
            return bundle.read_bytes()
    try:
        from plotly.offline import get_plotlyjs
    except ImportError:
        raise ReportError(MISSING_PLOTLY) from None
    return get_plotlyjs().encode("utf-8")


def _json(data) -> str:
    """Compact JSON for a <script> element ('</' escaped so no tag can end early)."""
    return json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")


def _sections(o: Outputs) -> list[str]:
    """The HTML of the page's panels, top to bottom (a robot's joints after the margins)."""
    joints = ['<section><div id="vsplan-joints"></div></section>'] if o.joints else []
    return [
        '<section id="views"><div id="vsplan-scene"></div><div id="vsplan-image"></div></section>',
        '<div id="controls"><button id="vsplan-play">\u25B6 play</button>'
        '<input type="range" id="vsplan-slider" min="0" max="0" value="0" step="1">'
        '<span id="vsplan-time"></span></div>',
        '<section><div id="vsplan-margins"></div></section>', *joints,
        f'<section id="summary"><h2>summary</h2>{_summary_html(o)}</section>',
        f'<section id="intrinsics"><h2>intrinsics</h2>{_intrinsics_html(o)}</section>',
    ]


def report_bytes(o: Outputs) -> bytes:
    """The whole page, UTF-8 (plotly.js goes in as the bytes of its bundle, never decoded:
    5 MB less to decode and encode); ReportError when plotly is missing."""
    js = _plotly_js()
    sc = o.scenario
    paths = _paths(o)
    data = {
        "scene": scene_figure(o, paths), "image": image_figure(o),
        "margins": margins_figure(o), "joints": joints_figure(o),
        "frames": frames(o, paths), "ellipse_samples": ELLIPSE_SAMPLES,
        "radii": [float(e.radius) for e in sc.target.entities],
        "baseline_end": float(o.baseline.t[-1]) if o.baseline is not None and len(o.baseline.t)
        else 0.0,
    }
    title = html.escape(f"vsplan report: {sc.name}")
    desc = html.escape(sc.description or "") if getattr(sc, "description", None) else ""
    head = "\n".join([
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{title}</title><style>{_CSS}</style>", "<script>"])
    tail = "\n".join([
        "</script></head><body>",
        f"<h1>{title}</h1>", f"<p>{desc}</p>" if desc else "",
        *_sections(o),
        f'<script type="application/json" id="vsplan-data">{_json(data)}</script>',
        f"<script>{_JS}</script>", "</body></html>", ""])
    return b"".join([head.encode("utf-8"), js, tail.encode("utf-8")])


def write_report(out_dir, outputs: Outputs | None = None, tables: dict | None = None,
                 scenario=None) -> Path:
    """Write OUT/report.html from the saved outputs, atomically; returns its path. tables:
    the CSV files' results.Table as just written, and scenario the validated Scenario of
    result.json (plots.load_outputs): they skip parsing the files and validating it again.

    OutputsError (one line) when OUT is unusable, ReportError when plotly is missing.
    """
    o = outputs if outputs is not None else load_outputs(out_dir, tables, scenario)
    if not o.scenario.has_truth and o.est_initial is not None and o.est_desired is not None:
        # a job from images without true poses: the estimated poses stand in for them
        o = replace(o, scenario=replace(o.scenario, initial=o.est_initial, desired=o.est_desired))
    path = Path(out_dir) / REPORT_NAME
    write_bytes_atomic(path, report_bytes(o))
    return path
