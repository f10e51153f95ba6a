#!/usr/bin/env python
"""Plan time with the robot against the free-camera plan on the same scene (issue #15 goal).

    python scripts/bench_joints.py               # every case, each in its own subprocess
    python scripts/bench_joints.py --cases ur5-three-spheres --repeats 3
    python scripts/bench_joints.py --transcription uniform   # the joint plans' transcription
    python scripts/bench_joints.py --cases paper-4.2+panda --mounts 6   # + 6 perturbed mounts

Cases: the two shipped robot scenes, and the paper's two scenes (§4.1, §4.2) with a UR5 or a
Panda mounted so that the camera at F° is the arm at a nominal pose (base = F°·(FK(q_nom)·
hand_eye)⁻¹), which makes the free plans there real solves; with ``--mounts K`` also K more
cases of each such scene, ``CASE@k``, whose nominal joints are moved by uniform draws in
±MOUNT_RAD (seed k): the same F° and free plan, another arm pose (how typical the nominal mount
is; docs/performance.md, issue #15 session 7). Each run is a fresh interpreter
(imports excluded, NLP builds included): `free` is ``plan_scenario`` with the true poses,
`joints` is ``arm.plan_joint_path`` (inverse kinematics of the end candidates, the free plan
followed by the arm) plus ``plan_path`` of the joint problem, started from that free plan,
with ``--transcription`` (planner.transcription of the joint plan only; default adaptive, the
free plan keeps the scene's).
The table gives the median over repeats, the status, solver iterations (summed over the
exchange rounds), the ratio joint/free of wall times and of process CPU times (steadier on
shared cores), the exchange rounds, the joint plan's seconds building (derivatives, NLPs),
solving and dense-checking (of the plan returned: the last end candidate tried) and the rest
(inverse kinematics of the end candidates, the follow of the free plan, Python), and the load
average (1 min) before each case; the goal is joints <= 3x free.

Where either plan is a straight line verified by the dense check alone (no NLP built), the
ratio compares a solve with none; the columns `NLP` then time both plans again with
``plan_path(straight_line=False)`` (each solves its NLP from its own straight line, as it must
when the line fails), and `nlp ratio` is joints/free of those: the cost of the same work.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = {"ur5-three-spheres": "ur5_three_spheres.yaml",
           "panda-sphere-points": "panda_sphere_points.yaml"}
PAPER = {"paper-4.2": "paper_three_spheres.yaml", "paper-4.1": "paper_sphere_points_obstacle.yaml"}
#: nominal joints (rad) and hand-eye offset (metres) of the mounted arms
ARMS = {"ur5": ([0.3, -1.7, 1.7, -1.57, -1.57, 0.0], [0, 0, 0.05]),
        "panda": ([0.0558272, 0.755322, 0.2545442, -1.308447, -0.1947326, 2.0397057, 2.4263311],
                  [0.05, 0, 0])}
CASES = list(SHIPPED) + [f"{p}+{a}" for p in PAPER for a in ARMS]
#: half-width (rad) of the uniform draws that move a perturbed mount's nominal joints
MOUNT_RAD = 0.05


def scene(case: str):
    """The Scenario of a case."""
    import numpy as np

    from vsplan.geometry import Pose, compose, invert, rotvec_from_matrix
    from vsplan.robot import load_robot
    from vsplan.scenario import load_scenario, scenario_from_dict
    from vsplan.spec import load_yaml

    if case in SHIPPED:
        return load_scenario(ROOT / "scenarios" / SHIPPED[case])
    case, _, mount = case.partition("@")
    paper, model = case.split("+")
    data = load_yaml((ROOT / "scenarios" / PAPER[paper]).read_text())
    q, he = ARMS[model]
    if mount:
        q = (np.array(q) + np.random.default_rng(int(mount)).uniform(-MOUNT_RAD, MOUNT_RAD,
                                                                     len(q))).tolist()
    scale = {"m": 1.0, "cm": 100.0, "mm": 1000.0}[data.get("units", "mm")]
    H = np.array(load_robot(model).fk(np.array(q)))
    flange = Pose(H[:3, :3], H[:3, 3] * scale)
    hand_eye = Pose(np.eye(3), np.array(he, float) * scale)
    p = data["poses"]["initial"]
    F0 = Pose.from_rotvec(p["rotvec"], p["t"])
    base = compose(F0, invert(compose(flange, hand_eye)))
    data = dict(data, name=case)
    data["robot"] = {"model": model, "q_initial": q,
                     "base": {"rotvec": rotvec_from_matrix(base.R).tolist(), "t": base.t.tolist()},
                     "hand_eye": {"rotvec": [0, 0, 0], "t": hand_eye.t.tolist()}}
    del data["poses"]["initial"]  # derived from q_initial
    return scenario_from_dict(data)


def iterations(plan) -> int:
    """Solver iterations of a plan's exchange rounds summed (its own count when uniform)."""
    log = (plan.transcription or {}).get("round_log") or []
    return sum(r["iterations"] for r in log) if log else plan.iterations


def run_one(case: str, mode: str, transcription: str = "adaptive") -> dict:
    """Time one plan of a case in this process (joint plans with that transcription); mode
    free | joints, with suffix -nlp both plans skip the straight-line shortcut."""
    from dataclasses import replace

    import numpy as np

    from vsplan import arm
    from vsplan.planner import plan_scenario, problem_from_scenario

    sc = scene(case)
    mode, _, nlp = mode.partition("-")
    opts = {"straight_line": False} if nlp else {}
    t0, c0 = time.perf_counter(), time.process_time()
    free = plan_scenario(sc, **opts)
    t1, c1 = time.perf_counter(), time.process_time()
    out = {"free_s": t1 - t0, "free_cpu": c1 - c0, "free_status": free.status,
           "free_iter": free.iterations, "free_iter_sum": iterations(free)}
    if mode == "joints":
        problem = problem_from_scenario(sc, sc.initial, sc.desired)
        problem = replace(problem, config=replace(problem.config, transcription=transcription))
        t2, c2 = time.perf_counter(), time.process_time()
        jp = arm.plan_joint_path(sc, problem, free, **opts)
        t3, c3 = time.perf_counter(), time.process_time()
        out.update(joints_s=t3 - t2, joints_cpu=c3 - c2, joints_status=jp.status,
                   joints_iter=jp.iterations, joints_iter_sum=iterations(jp),
                   joints_build_s=jp.build_time_s, joints_solve_s=jp.solve_time_s,
                   joints_check_s=jp.dense_check_time_s,
                   rounds=jp.transcription.get("rounds"),
                   q_end=np.asarray(jp.q_end).round(3).tolist(), message=jp.message[:90])
    return out


def _run(case: str, mode: str, args) -> dict:
    """run_one in a fresh interpreter (its NLP builds and imports its own; imports untimed)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    try:
        p = subprocess.run([sys.executable, __file__, "--one", case, mode, "--transcription",
                            args.transcription], env=env, capture_output=True, text=True,
                           timeout=args.timeout)
        return json.loads(p.stdout.strip().splitlines()[-1])
    except (subprocess.TimeoutExpired, IndexError, json.JSONDecodeError) as exc:
        return {"error": type(exc).__name__}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="*", default=CASES, choices=CASES)
    ap.add_argument("--mounts", type=int, default=0,
                    help="also this many perturbed mounts of each paper case (CASE@1 ..)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per run")
    ap.add_argument("--transcription", choices=("adaptive", "uniform"), default="adaptive",
                    help="planner.transcription of the joint plans")
    ap.add_argument("--one", nargs=2, metavar=("CASE", "MODE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(*args.one, args.transcription)))
        return 0
    cases = [c for c in args.cases for c in
             [c] + ([f"{c}@{k}" for k in range(1, args.mounts + 1)] if c not in SHIPPED else [])]
    print(f"joint plans: planner.transcription = {args.transcription}")
    print(f"{'case':<24}{'load':>6}{'free s':>9}{'it':>5}  {'free status':<12}"
          f"{'joints s':>9}{'it':>5}  {'joints status':<14}{'ratio':>7}{'cpu':>7}{'rounds':>7}"
          f"{'build':>7}{'solve':>7}{'check':>7}{'rest':>7}"
          f"{'NLP free':>9}{'joints':>9}{'ratio':>7}{'cpu':>7}")
    for case in cases:
        runs, load = [], os.getloadavg()[0]
        for _ in range(args.repeats):
            # free and joint plans in separate interpreters: each pays its own NLP builds
            res = {mode: _run(case, mode, args) for mode in ("free", "joints")}
            if res["free"].get("free_iter") == 0 or res["joints"].get("joints_iter") == 0:
                res.update({f"{m}-nlp": _run(case, f"{m}-nlp", args) for m in ("free", "joints")})
            runs.append(res)

        def med(mode, key):
            vals = [r[mode][key] for r in runs if mode in r and key in r[mode]]
            return statistics.median(vals) if vals else float("nan")

        free_s, joints_s = med("free", "free_s"), med("joints", "joints_s")
        cpu = med("joints", "joints_cpu") / med("free", "free_cpu")
        free_nlp, joints_nlp = med("free-nlp", "free_s"), med("joints-nlp", "joints_s")
        last = runs[-1]
        nlp_cpu = med("joints-nlp", "joints_cpu") / med("free-nlp", "free_cpu")
        nlp = (f"{free_nlp:9.2f}{joints_nlp:9.2f}{joints_nlp / free_nlp:7.2f}{nlp_cpu:7.2f}"
               if "free-nlp" in last else f"{'-':>9}{'-':>9}{'-':>7}{'-':>7}")
        keys = [f"joints_{k}_s" for k in ("build", "solve", "check")]
        parts = [med("joints", k) for k in keys]
        rest = [r["joints"]["joints_s"] - sum(r["joints"][k] for k in keys) for r in runs
                if all(k in r.get("joints", {}) for k in ["joints_s", *keys])]
        parts.append(statistics.median(rest) if rest else float("nan"))  # each run's own rest
        print(f"{case:<24}{load:6.2f}{free_s:9.2f}{last['free'].get('free_iter_sum', -1):5d}  "
              f"{last['free'].get('free_status', last['free'].get('error')):<12}"
              f"{joints_s:9.2f}{last['joints'].get('joints_iter_sum', -1):5d}  "
              f"{last['joints'].get('joints_status', last['joints'].get('error')):<14}"
              f"{joints_s / free_s:7.2f}{cpu:7.2f}{last['joints'].get('rounds') or '-':>7}"
              + "".join(f"{v:7.2f}" for v in parts) + nlp, flush=True)
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
