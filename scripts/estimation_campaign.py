"""Fixed vs refined intrinsics, measured: pose errors, success and violation rates (issue 17).

Cells: the two scenes of scenarios/campaigns/robustness.yaml with its perturbation (noise
0.5 px clipped at 1 px, each of fx, fy, cx, cy off by 0-5 %), and generated scenes (3-6 spheres,
0-2 points, no obstacle, calibration error up to 0-5 %, noise 0.5 px). Every run is estimated
with estimation.intrinsics fixed and refine on the same images (paired); the first
--solve-runs runs of each cell are also solved end to end (plan, track) with both settings.

    python scripts/estimation_campaign.py [--runs 60] [--solve-runs 15] [--out out/estimation]

Prints the markdown table (also OUT/table.md), writes OUT/runs.json and the figure
OUT/error_vs_calibration.png (--figure PATH to put it elsewhere). Deterministic in --seed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from vsplan.campaign import calibration_errors_pct, draw_perturbation, perturb, run_streams
from vsplan.estimation import estimate_relative_pose
from vsplan.generate import generate_scenario
from vsplan.pipeline import solve
from vsplan.scenario import load_scenario, validate_scenario

ROOT = Path(__file__).resolve().parent.parent
MODES = ("fixed", "refine")
ROBUSTNESS = {"noise_std_px": (0.5, 0.5), "calibration_pct": (0.0, 5.0)}


def scene(cell: str, seed: int, index: int):
    """(scenario, noise seed) of run index of a cell; deterministic in (seed, cell, index)."""
    rng, run_seed, gen_seed = run_streams(seed, index)
    if cell == "generated":
        ns, npnt = int(rng.integers(3, 7)), int(rng.integers(0, 3))
        pct = float(rng.uniform(0.0, 5.0))
        return generate_scenario(ns, npnt, 0, gen_seed, calibration_pct=pct,
                                 noise_std_px=0.5), run_seed
    base = load_scenario(ROOT / "scenarios" / f"{cell}.yaml")
    for _ in range(20):  # a draw that does not validate is redrawn (as the campaign does)
        sc = perturb(base, draw_perturbation(rng, ROBUSTNESS), noise_clip_px=1.0)
        try:
            return validate_scenario(sc), run_seed
        except Exception:
            continue
    raise RuntimeError(f"{cell} run {index}: no valid perturbation in 20 draws")


def with_mode(sc, mode: str):
    return dataclasses.replace(sc, estimation=dataclasses.replace(sc.estimation, intrinsics=mode))


def one_run(cell: str, seed: int, index: int, full: bool) -> list[dict]:
    sc, run_seed = scene(cell, seed, index)
    calib = float(np.max(np.abs(calibration_errors_pct(sc))))
    dist = float(np.linalg.norm(sc.desired.t - sc.initial.t))
    rows = []
    for mode in MODES:
        s = with_mode(sc, mode)
        t0 = time.perf_counter()
        est = estimate_relative_pose(s, run_seed)
        row = {"cell": cell, "index": index, "mode": mode, "calib_pct": calib,
               "spheres": len(sc.target.spheres), "points": len(sc.target.points),
               "converged": bool(est.converged), "rot_deg": est.rotation_error_deg,
               "trans_pct": 100.0 * est.translation_error / dist,
               "refined": bool(est.intrinsics.get("refined", False)),
               "fallback": est.intrinsics.get("reason", "") if mode == "refine" else "",
               "estimate_s": time.perf_counter() - t0}
        if full:
            res = solve(s, None, run_seed, progress=None)
            row["status"] = res.status
            row["violations"] = len(res.tracking.violations) if res.tracking is not None else None
        rows.append(row)
    return rows


def _pct(v, q):
    v = np.asarray([x for x in v if np.isfinite(x)], float)
    return float(np.percentile(v, q)) if v.size else float("nan")


def table(rows: list[dict]) -> str:
    head = ("| cell | K | runs | est. converged | refined | rotation deg median / p95 "
            "| translation % median / p95 | solved runs | success | with violations |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for cell in dict.fromkeys(r["cell"] for r in rows):
        for mode in MODES:
            rs = [r for r in rows if r["cell"] == cell and r["mode"] == mode]
            conv = [r for r in rs if r["converged"]]
            solved = [r for r in rs if "status" in r]
            ok = sum(r["status"] == "success" for r in solved)
            viol = sum(bool(r.get("violations")) for r in solved)
            rot = [r["rot_deg"] for r in conv]
            tr = [r["trans_pct"] for r in conv]
            refined = sum(r["refined"] for r in rs) if mode == "refine" else "-"
            lines.append(
                f"| {cell} | {mode} | {len(rs)} | {len(conv)} | {refined} "
                f"| {_pct(rot, 50):.2f} / {_pct(rot, 95):.2f} | {_pct(tr, 50):.2f} / {_pct(tr, 95):.2f} "
                f"| {len(solved)} | {ok} | {viol} |")
    return head + "\n".join(lines) + "\n"


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = list(dict.fromkeys(r["cell"] for r in rows))
    fig, axes = plt.subplots(2, len(cells), figsize=(4.2 * len(cells), 6.4), squeeze=False)
    style = {"fixed": ("tab:red", "o"), "refine": ("tab:blue", "s")}
    for j, cell in enumerate(cells):
        for i, (key, label) in enumerate((("rot_deg", "rotation error (deg)"),
                                          ("trans_pct", "translation error (%)"))):
            ax = axes[i, j]
            for mode in MODES:
                rs = [r for r in rows if r["cell"] == cell and r["mode"] == mode]
                x = np.array([r["calib_pct"] for r in rs])
                y = np.array([r[key] if r["converged"] else np.nan for r in rs])
                c, m = style[mode]
                ax.scatter(x, y, s=12, c=c, marker=m, alpha=0.6, label=f"K {mode}")
                ax.scatter(x[np.isnan(y)], np.zeros(np.isnan(y).sum()), s=30, c=c, marker="x")
            ax.set_yscale("log")
            ax.set_xlabel("calibration error, max over fx, fy, cx, cy (%)")
            ax.set_ylabel(label)
            if i == 0:
                ax.set_title(cell)
                ax.axhline(1.0, color="k", lw=0.6, ls=":")
            else:
                ax.axhline(2.0, color="k", lw=0.6, ls=":")
            ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("Relative pose of F* in F°: K fixed vs refined (x on the axis: not converged)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=60, help="runs per cell (estimation, both K)")
    ap.add_argument("--solve-runs", type=int, default=15,
                    help="of those, how many are also solved end to end (both K)")
    ap.add_argument("--seed", type=int, default=17)
    ap.add_argument("--cells", nargs="+",
                    default=["paper_three_spheres", "paper_sphere_points_obstacle", "generated"])
    ap.add_argument("--out", type=Path, default=Path("out/estimation"))
    ap.add_argument("--figure", type=Path, default=None)
    args = ap.parse_args(argv)
    rows, t0 = [], time.perf_counter()
    for cell in args.cells:
        for i in range(args.runs):
            rows += one_run(cell, args.seed, i, i < args.solve_runs)
            print(f"\r{cell}: {i + 1}/{args.runs} runs, {time.perf_counter() - t0:.0f} s",
                  end="", file=sys.stderr, flush=True)
        print(file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "runs.json").write_text(json.dumps(rows, indent=1))
    text = table(rows)
    (args.out / "table.md").write_text(text)
    figure(rows, args.figure or args.out / "error_vs_calibration.png")
    print(text)
    est_s = [r["estimate_s"] for r in rows]
    for mode in MODES:
        t = [r["estimate_s"] for r in rows if r["mode"] == mode]
        print(f"estimation time, K {mode}: median {1e3 * np.median(t):.0f} ms, "
              f"p95 {1e3 * np.percentile(t, 95):.0f} ms over {len(t)} runs")
    print(f"total {time.perf_counter() - t0:.0f} s for {len(est_s)} estimates")
    return 0


if __name__ == "__main__":
    sys.exit(main())
