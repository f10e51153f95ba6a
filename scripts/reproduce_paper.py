#!/usr/bin/env python
"""Solve the paper's two scenes and write the figures that correspond to its Figs. 3, 5 and 6.

    python scripts/reproduce_paper.py -o paper_figures [--format png|pdf|svg] [--seed N]

Shen & Chesi 2012: §4.2 (three spheres) is shown in Fig. 3 (a-e); §4.1 (a sphere, two points
and an obstacle) in Figs. 5 (a-b) and 6 (a-e). Each scene is solved once with `vsplan solve`'s
pipeline into DIR/runs/<scene>/ (result.json, plan.csv, tracking.csv, baseline.csv and the
full set of vsplan figures in figures/); the paper-numbered figures are drawn from those saved
outputs into DIR/, and DIR/README.md says what each one shows, with the numbers behind it.

The paper's figure captions were not available to us: Fig. 3 follows the panel list of the
issue (scene, view at F°, view at F*, planned/executed image trajectories, plain IBVS image
trajectories); for §4.1, Fig. 5 holds the two 3-D views (planned/executed path, baseline path)
and Fig. 6 the five image panels, by analogy with Fig. 3. README.md states this too.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from vsplan import plots  # noqa: E402
from vsplan.pipeline import solve  # noqa: E402
from vsplan.scenario import write_text_atomic  # noqa: E402

SCENES = {
    "three_spheres": ROOT / "scenarios" / "paper_three_spheres.yaml",  # §4.2
    "sphere_points_obstacle": ROOT / "scenarios" / "paper_sphere_points_obstacle.yaml",  # §4.1
}


def _fmt(v, unit: str = "") -> str:
    return "-" if v is None else f"{v:.3g}{(' ' + unit) if unit else ''}"


def _margins_line(o: plots.Outputs, section: str) -> str:
    d = o.result.get(section) or {}
    mm = d.get("min_margin") or {}
    units = {"fov": "px", "occlusion": "deg"}
    return ", ".join(f"{k} {_fmt(v, units.get(k, o.units))}" for k, v in mm.items())


def _violations_line(o: plots.Outputs, section: str) -> str:
    viol = (o.result.get(section) or {}).get("violations") or []
    if not viol:
        return "no violation"
    return "; ".join(f"{v['constraint']} (worst {v['worst_margin']:.3g} "
                     f"{o.units if v['unit'] == 'length' else v['unit']} at "
                     f"t = {v['worst_time_s']:.2f} s)" for v in viol)


def _kinds_said(o: plots.Outputs, section: str) -> str:
    """What the violations of a run mean, in words, from their kinds."""
    kinds = {v["kind"] for v in (o.result.get(section) or {}).get("violations") or []}
    words = {"visibility": "the obstacle comes between the camera and the target",
             "collision": "the camera enters an obstacle or a target sphere",
             "occlusion": "target images overlap", "fov": "the target leaves the image",
             "depth": "the target gets behind the camera"}
    said = [words[k] for k in words if k in kinds]
    return ("; ".join(said) + ". ") if said else ""


def _panels(o: plots.Outputs, which: str) -> list[tuple[str, object, str]]:
    """(file stem, figure, what it shows) of one paper figure set."""
    sc = o.scenario
    tr = o.result.get("tracking") or {}
    if which == "three_spheres":
        return [
            ("fig3a_scene", plots.figure_scene(
                o, title="Fig. 3(a) — §4.2 three spheres: scene, planned, executed and plain-IBVS "
                "camera paths"),
             "3-D scene in the world frame (= F*): the three target spheres, camera frustums at "
             "F° and F* and along the executed path, the planned path (estimated F° composed "
             "with the plan), the executed path (true poses) and the plain-IBVS path; red "
             "crosses: camera where each baseline violation is worst. Equal axis scales, mm."),
            ("fig3b_view_initial", plots.figure_view(
                o, "initial", title="Fig. 3(b) — §4.2: camera view at F° (true pose and K)"),
             "The true image at F° (800 x 600 px, true K, no noise): the three sphere images "
             "(ellipses); red dotted: the image border moved in by the required margin."),
            ("fig3c_view_desired", plots.figure_view(
                o, "desired", title="Fig. 3(c) — §4.2: camera view at F* (true pose and K)"),
             "The true image at F*, the goal of the servo."),
            ("fig3d_image_trajectories", plots.figure_image_trajectories(
                o, title="Fig. 3(d) — §4.2: planned (dashed) and executed (solid) image "
                "trajectories"),
             "Sphere-centroid trajectories in the image: planned (planning model, K_estimated, "
             "dashed) and executed (measured, solid); start o, end ◇; faint: the true images at "
             f"the start and end of the execution. Execution: {_violations_line(o, 'tracking')}; "
             f"min margins {_margins_line(o, 'tracking')}."),
            ("fig3e_baseline_image", plots.figure_image_baseline(
                o, title="Fig. 3(e) — §4.2: plain IBVS image trajectories (no planning)"),
             "Plain IBVS from F° to s*: measured centroid trajectories (a dot per 20 ms step); "
             "red: steps where a constraint is violated, red x and red outlines: the entities "
             "and their true images where each violation is worst. "
             f"{_violations_line(o, 'baseline')}."),
        ]
    return [
        ("fig5a_scene", plots.figure_scene(
            o, runs=("plan", "tracking"),
            title="Fig. 5(a) — §4.1 sphere, two points, obstacle: planned and executed paths"),
         "3-D scene: the sphere, the two points, the box obstacle (grey), frustums at F°, F* and "
         "along the executed path, the planned (dashed) and executed (solid) camera paths. "
         f"Execution: {_violations_line(o, 'tracking')}; min margins "
         f"{_margins_line(o, 'tracking')}."),
        ("fig5b_scene_baseline", plots.figure_scene(
            o, runs=("baseline",), frustums_along="baseline",
            title="Fig. 5(b) — §4.1: the plain-IBVS camera path and the obstacle"),
         "The same scene with the plain-IBVS camera path and frustums along it; red crosses: "
         f"camera where each violation is worst. {_violations_line(o, 'baseline')}."),
        ("fig6a_view_initial", plots.figure_view(
            o, "initial", title="Fig. 6(a) — §4.1: camera view at F° (true pose and K)"),
         "The true image at F°: the sphere's ellipse and the two points."),
        ("fig6b_view_desired", plots.figure_view(
            o, "desired", title="Fig. 6(b) — §4.1: camera view at F* (true pose and K)"),
         "The true image at F*."),
        ("fig6c_planned_image", plots.figure_image_trajectories(
            o, show=("plan",), title="Fig. 6(c) — §4.1: planned image trajectories"),
         "Planned image trajectories (planning model: K_estimated, estimated F°): sphere "
         f"centroid and points; start o, end ◇. Plan min margins {_margins_line(o, 'plan')}."),
        ("fig6d_executed_image", plots.figure_image_trajectories(
            o, show=("tracking",), title="Fig. 6(d) — §4.1: executed image trajectories "
            "(closed-loop IBVS tracking the plan)"),
         "Measured image trajectories of the execution (true camera, true K, 0.5 px noise), "
         f"final error {_fmt(100 * (tr.get('final_translation_error_relative') or 0))} % of the "
         f"distance / {_fmt(tr.get('final_rotation_error_deg'), 'deg')}."),
        ("fig6e_baseline_image", plots.figure_image_baseline(
            o, title="Fig. 6(e) — §4.1: plain IBVS image trajectories (no planning)"),
         "Plain IBVS image trajectories with the violations marked where they happen: "
         f"{_kinds_said(o, 'baseline')}{_violations_line(o, 'baseline')}."),
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--output", default="paper_figures", metavar="DIR",
                    help="output directory (default: ./paper_figures)")
    ap.add_argument("--format", choices=plots.FORMATS, default="png", help="figure format")
    ap.add_argument("--seed", type=int, default=None, help="noise seed (default: each scene's)")
    args = ap.parse_args(argv)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    index = ["# The paper's figures, reproduced by vsplan", "",
             "Written by `python scripts/reproduce_paper.py`. Shen & Chesi 2012, *Visual "
             "servoing path-planning with spheres*: §4.2 (three spheres) is Fig. 3, §4.1 "
             "(a sphere, two points and an obstacle) Figs. 5 and 6.", "",
             "The paper's captions were not at hand: Fig. 3 follows the panel list (a) scene, "
             "(b) view at F°, (c) view at F*, (d) planned/executed image trajectories, (e) "
             "plain-IBVS image trajectories; for §4.1 the two 3-D views are put in Fig. 5 and "
             "the five image panels in Fig. 6, by analogy. The geometry the paper leaves out "
             "(points, obstacle, true K) is docs/design.md §6's choice.", "",
             "Colours: one per target entity in every figure; red only for violations and "
             "required margins; black/grey for camera paths and obstacles. Images: pixel (0, 0) "
             "top-left, v down.", ""]
    for key, scene in SCENES.items():
        run_dir = out / "runs" / key
        t0 = time.perf_counter()
        result = solve(scene, run_dir, seed=args.seed, progress=lambda line: print(f"  {line}"),
                       figures=args.format)
        print(f"{key}: {result.status} in {time.perf_counter() - t0:.1f} s")
        o = plots.load_outputs(run_dir)
        section = "§4.2" if key == "three_spheres" else "§4.1"
        index += [f"## {section}: {o.scenario.name} (`{scene.relative_to(ROOT)}`)", "",
                  f"Status: **{result.status}** ({result.reason}). Seed {o.result['seed']}. "
                  f"Full outputs and vsplan's own figures (margins along w and t, feature "
                  f"errors and velocities): `runs/{key}/`.", ""]
        for stem, fig, text in _panels(o, key):
            path = plots.save_figure(fig, out / f"{stem}.{args.format}", args.format)
            index.append(f"- [`{path.name}`]({path.name}): {text}")
            print(f"  wrote {path}")
        index.append("")
    write_text_atomic(out / "README.md", "\n".join(index))
    print(f"index: {out / 'README.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
