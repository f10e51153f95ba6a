"""The route search on obstacle scenes, one checkout against another (issue #16).

Plans the shipped obstacle scenes and generated ones (``vsplan.generate``: spheres, points,
obstacles, seed, rotation range) with the planner's defaults, true poses, each plan in its own
process (caches cold, as in `vsplan solve`), and prints a Markdown table: status, objective,
process CPU and wall time of ``plan_path``, screening starts, polishes, exchange rounds and
pairs. With --base OTHER_CHECKOUT every scene is planned by that checkout first, then by this
one, and the objectives are compared (a faster plan must not land in a worse optimum unnoticed).

    python scripts/route_search.py [--base /path/to/other/vsplan] [--quick]

Timings are noisy on a shared machine: quote the load average; CPU time is the steadier.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MARK = "ROUTE_JSON "
SHIPPED = ["paper_sphere_points_obstacle.yaml", "obstacle_course.yaml"]
GENERATED = ([(3, 2, 1, s, (20, 70)) for s in range(8)] + [(4, 0, 2, s, (20, 70)) for s in (3, 4, 5)]
             + [(5, 0, 1, s, (70, 120)) for s in (9, 11)] + [(4, 1, 1, 2, (100, 150))])


def child(spec: dict) -> None:
    """Plan one scene with the vsplan on sys.path; print its numbers as one JSON line."""
    from vsplan.generate import generate_scenario
    from vsplan.planner import plan_scenario
    from vsplan.scenario import load_scenario

    s = (load_scenario(ROOT / "scenarios" / spec["file"]) if "file" in spec
         else generate_scenario(*spec["gen"][:4], rotation_deg=tuple(spec["gen"][4])))
    c0, t0 = time.process_time(), time.perf_counter()
    p = plan_scenario(s)
    tr = p.transcription or {}
    print(MARK + json.dumps({
        "status": p.status, "objective": p.objective, "cpu": time.process_time() - c0,
        "wall": time.perf_counter() - t0, "tried": p.starts.get("tried"),
        "polished": p.starts.get("polished"), "rounds": tr.get("rounds"), "pairs": tr.get("pairs"),
        "N": p.collocation}))


def run(tree: Path, spec: dict, timeout: float) -> dict | None:
    env = {"PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"}
    try:
        out = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], cwd=tree,
                             env=env, capture_output=True, text=True, timeout=timeout).stdout
    except subprocess.TimeoutExpired:
        return None
    lines = [ln for ln in out.splitlines() if ln.startswith(MARK)]
    return json.loads(lines[-1][len(MARK):]) if lines else None


def cell(r: dict | None) -> str:
    if r is None:
        return "no result | | | |"
    status = "" if r["status"] == "success" else f" {r['status']}"
    return (f"{r['objective']:.6f}{status} | {r['cpu']:.2f} / {r['wall']:.2f} s | "
            f"{r['tried']} / {r['polished']} | {r['rounds'] or '-'} / {r['pairs']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, help="another checkout to plan every scene with first")
    ap.add_argument("--quick", action="store_true", help="the shipped scenes and 4 generated ones")
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(json.loads(args.child))
        return 0
    specs = [{"file": f} for f in SHIPPED] + [{"gen": list(g)} for g in
                                              (GENERATED[:4] if args.quick else GENERATED)]
    trees = ([args.base.resolve()] if args.base else []) + [ROOT]
    cols = "objective | CPU / wall | starts / polished | rounds / pairs"
    print("| scene | " + " | ".join(f"{t.name}: {cols}" for t in trees)
          + (" | objective rel" if args.base else "") + " |")
    print("|---" * (1 + 4 * len(trees) + bool(args.base)) + "|")
    for spec in specs:
        name = spec.get("file") or "({},{},{}) seed {}, {}-{} deg".format(*spec["gen"][:4], *spec["gen"][4])
        rs = [run(t, spec, args.timeout) for t in trees]
        rel = ""
        if args.base and all(r is not None and r["status"] == "success" for r in rs):
            rel = f" | {(rs[1]['objective'] - rs[0]['objective']) / abs(rs[0]['objective']):+.1e}"
        print(f"| {name} | " + " | ".join(cell(r) for r in rs) + rel + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
