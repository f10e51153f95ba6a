"""Total IPOPT iterations of plan_path over a fixed set of scenes (issue #16: exchange changes).

Every solve a plan makes (screening, exchange rounds and their re-solves, phase 1, refinement)
is counted; the time limit is set far beyond what a plan takes, so the counts, statuses and
objectives do not depend on the machine or its load (the wall times printed do).

* default set (docs/performance.md, session 7): §4.2, §4.1, the 180 deg fly-around,
  obstacle_course, two_spheres_three_points, and the first 15 scenes of
  tests/transcription_cases.py at the planner's default settings;
* --hard: the scenes that failed at session 7's end: generate_scenario(4, 1, 1, 2, 100-150 deg)
  and rotation-sweep runs 50, 60, 79 (estimated poses, as the campaign plans them);
  planner.max_cpu_time is set to 30 s of wall time there (600 s in the default set) unless
  --time-limit is given.

    python scripts/exchange_iterations.py [--hard] [--only NAME] [--time-limit S]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # transcription_cases

from vsplan import planner  # noqa: E402


def default_set() -> dict:
    """name -> (scenario, initial, desired) of the session-7 set."""
    import transcription_cases as cases
    from vsplan.scenario import load_scenario

    out = {}
    for f in ("paper_three_spheres", "paper_sphere_points_obstacle", "fly_around_180",
              "obstacle_course", "two_spheres_three_points"):
        sc = load_scenario(ROOT / "scenarios" / f"{f}.yaml")
        out[f] = (sc, sc.initial, sc.desired)
    for k in range(15):
        sc = cases.scene(k)
        out[f"cases[{k}]"] = (sc, sc.initial, sc.desired)
    return out


def hard_set() -> dict:
    """The scenes that failed at session 7's end (the sweep's with their estimated poses)."""
    from vsplan import campaign, pipeline
    from vsplan.generate import generate_scenario

    sc = generate_scenario(4, 1, 1, 2, rotation_deg=(100, 150))
    out = {"gen(4,1,1) seed 2": (sc, sc.initial, sc.desired)}
    c = campaign.load_campaign(ROOT / "scenarios" / "campaigns" / "rotation_sweep.yaml")
    tasks = campaign.make_tasks(c, "vsplan.campaign:pipeline_run")
    for i in (50, 60, 79):
        s, row = campaign.prepare_run(tasks[i])
        est = pipeline.estimate(s, row["seed"])
        out[f"sweep run {i}"] = (pipeline.believed_scenario(s, est), est.initial, est.desired)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hard", action="store_true", help="the session-7 failures instead")
    ap.add_argument("--only", help="one scene by name")
    ap.add_argument("--time-limit", type=float, default=None,
                    help="planner.max_cpu_time (s of wall time; default 600, --hard 30)")
    args = ap.parse_args(argv)
    limit = args.time_limit if args.time_limit is not None else 30.0 if args.hard else 600.0
    scenes = hard_set() if args.hard else default_set()
    count = {"iterations": 0, "solves": 0}
    solve_once = planner._solve_once

    def counted(*a, **k):
        out = solve_once(*a, **k)
        count["iterations"] += max(out.iterations, 0)
        count["solves"] += 1
        return out

    planner._solve_once = counted
    print("| scene | status | objective | IPOPT iterations | solves | rounds | CPU s | wall s |")
    print("|---|---|---|---|---|---|---|---|")
    total = 0
    for name, (sc, initial, desired) in scenes.items():
        if args.only and name != args.only:
            continue
        sc = replace(sc, planner=replace(sc.planner, max_cpu_time=limit))
        count.update(iterations=0, solves=0)
        t0, c0 = time.perf_counter(), time.process_time()
        plan = planner.plan_scenario(sc, initial, desired)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        total += count["iterations"]
        rounds = (plan.transcription or {}).get("rounds", "-")
        print(f"| {name} | {plan.status} | {plan.objective:.6f} | {count['iterations']} | "
              f"{count['solves']} | {rounds} | {cpu:.2f} | {wall:.2f} |", flush=True)
    print(f"| total | | | {total} | | | | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
