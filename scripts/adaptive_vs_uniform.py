"""Adaptive (exchange) against uniform transcription on 30 generated scenes, 0-180 deg (issue #16).

The comparison of tests/test_transcription.py (scenes, settings and oracle in
tests/transcription_cases.py), printed as a table with each plan's wall time: 3 entities, no
obstacle, five scenes per rotation bin (0-60, 60-120, 120-150, 150-170, 170-180, exactly 180
deg), plan only, both transcriptions from the same problem with iteration caps deciding every
verdict; where both succeed they should reach the same local optimum (objective rel 1e-4), and
every success must pass the oracle on 10,001 samples of w. The options change the planner
settings (e.g. the planner's defaults: --collocation 50 --dense-samples 2001 --max-iter 500
--max-refinements 3 --time-limit 30 --straight-line); a time limit a plan comes near is
reported, since its verdict then depends on the machine.

    python scripts/adaptive_vs_uniform.py [--scenes 30] [--first 0] [options]

Exit 1 on different optima, a success the oracle rejects, or a plan near its time limit.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the oracles
import transcription_cases as cases  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=cases.N_SCENES)
    ap.add_argument("--first", type=int, default=0, help="first scene index")
    s = cases.SETTINGS
    ap.add_argument("--collocation", type=int, default=s["collocation"])
    ap.add_argument("--dense-samples", type=int, default=s["dense_samples"])
    ap.add_argument("--max-iter", type=int, default=s["max_iter"])
    ap.add_argument("--max-refinements", type=int, default=s["max_refinements"])
    ap.add_argument("--time-limit", type=float, default=s["max_cpu_time"],
                    help="planner.max_cpu_time of each plan (s of wall time)")
    ap.add_argument("--straight-line", action="store_true",
                    help="return a densely verified straight line without solving (the default "
                         "plan flow; the test solves every scene)")
    args = ap.parse_args(argv)
    settings = {"collocation": args.collocation, "dense_samples": args.dense_samples,
                "max_iter": args.max_iter, "max_refinements": args.max_refinements,
                "max_cpu_time": args.time_limit}
    print(cases.HEADER, flush=True)
    bad, both, detours, worst = [], [], [], {m: [] for m in cases.MODES}
    t0 = time.perf_counter()
    for k in range(args.first, args.first + args.scenes):
        res = cases.compare(k, settings, args.straight_line)
        wrong = [w for ws in cases.problems(res).values() for w in ws]
        bad += [(k, res["seed"], w) for w in wrong]
        for m in cases.MODES:
            if res[m].success:
                worst[m].append(min(res[f"{m}_oracle"].values()))
        if res["rel"] is not None:
            both.append(k)
            if res["detour"]:
                detours.append(k)
        print(cases.describe(res) + ("  <- " + "; ".join(wrong) if wrong else ""), flush=True)
    print(f"\nboth succeed: {len(both)} of {args.scenes} scenes, {len(detours)} of them detours "
          f"(the oracle rejects the straight line) {detours}; "
          f"{time.perf_counter() - t0:.1f} s in all")
    for m in cases.MODES:
        print(f"{m}: {len(worst[m])} successes, worst oracle margin minus requirement "
              f"{min(worst[m], default=float('nan')):.3g} (over kinds, their units)")
    for k, seed, w in bad:
        print(f"scene {k} (seed {seed}): {w}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
