"""What tracking and plain IBVS do through the arm on the robot scenes, over seeds (issue #15).

    PYTHONPATH=. python scripts/arm_outcomes.py [SCENARIO ...] [--seeds 0 1 2 3 4]

For each scenario with a robot and each seed: the job's status, the plan used, and for the
tracking and the baseline (both executed through the arm, vsplan.arm_servo) the arm's outcome
(joint_limit / near_singularity / speed_limited / ok), the stop (joint, time), the largest
requested joint-speed ratio and the smallest singular value of the camera Jacobian; then the
simulation time of each run through the arm and as a free camera (same scene, same seed).
Default scenarios: the shipped scenarios/ur5_three_spheres.yaml and panda_sphere_points.yaml.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = [ROOT / "scenarios" / "ur5_three_spheres.yaml",
           ROOT / "scenarios" / "panda_sphere_points.yaml"]


def _cell(run: dict | None) -> str:
    if not run:
        return "-"
    a = run.get("arm") or {}
    stop = a.get("stop")
    where = f" {stop['constraint']} at t={stop['time_s']:.2f} s" if stop else ""
    asked = (a.get("speed_limited") or {}).get("max_requested_ratio")
    return (f"{'success' if run['success'] else 'failed'}: {a.get('outcome')}{where}"
            + (f", asked {asked:.3g}x speed" if asked else "")
            + f", sigma_min {a.get('min_singular_value', float('nan')):.2g}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", type=Path, default=DEFAULT)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    args = ap.parse_args()
    from vsplan import pipeline
    from vsplan.servo import track_plan

    print(f"load average {os.getloadavg()[0]:.2f}")
    for path in args.scenarios:
        sc, info = pipeline.validate(path)
        for seed in args.seeds:
            res = pipeline.solve((sc, info), progress=None, seed=seed)
            d = res.to_dict()
            used = (d.get("robot") or {}).get("plan_used", "camera")
            print(f"{sc.name} seed {seed}: {d['status']} (plan: {used})")
            print(f"  tracking: {_cell(d.get('tracking'))}")
            print(f"  baseline: {_cell(d.get('baseline'))}")
            if res.plan is not None and res.plan.success and res.s_desired is not None:
                down = pipeline.believed_scenario(sc, res.estimate)
                times = []
                for arm in (True, False):
                    t0 = time.perf_counter()
                    run = track_plan(down, res.plan, res.s_desired, seed, arm=arm)
                    times.append((time.perf_counter() - t0, run.steps))
                (ta, na), (tf, nf) = times
                print(f"  tracking simulation: through the arm {ta:.3f} s ({na} steps, "
                      f"{1e6 * ta / na:.0f} us/step), free camera {tf:.3f} s ({nf} steps, "
                      f"{1e6 * tf / nf:.0f} us/step)")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
