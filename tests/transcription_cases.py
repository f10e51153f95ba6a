"""Adaptive against uniform transcription on 30 generated scenes up to 180 deg (issue #16).

The scenes (vsplan.generate, what `vsplan generate --rotation-deg LO HI` writes), the planner
settings, one scene's pair of plans and its independent check; shared by
tests/test_transcription.py (CI) and scripts/adaptive_vs_uniform.py (the table, with timings).

* Scenes: the fewest entities that fix the pose (3 spheres, or 1 sphere + 2 points), no
  obstacle, five per rotation bin, two thirds of them from 120 to 180 deg (five exactly 180).
* Settings: iteration caps (planner.max_iter, the exchange's MAX_ROUNDS, the screening's
  SCREEN_MAX_ITER, max_refinements) decide every verdict; the time limit is far beyond what a
  plan takes, and a plan that uses a quarter of it counts as a problem, so the verdicts do not
  depend on the machine or its load. A small grid (N = 20, 401 dense samples) keeps the cost.
* Both transcriptions solve (plan_path(straight_line=False)): a scene whose straight line
  holds still exercises the exchange, which must find that line again.
* The check: every success is re-checked on SAMPLES values of w by tests/plan_oracle (the
  path formula with SciPy's rotations, its ends against the scenario's poses, tangent-ray pixel
  extremes checked against oracles.sphere_pixel_extremes, cone angles, depths, distances),
  never by vsplan.constraints.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from plan_oracle import plan_shortfall
from vsplan import planner
from vsplan.generate import generate_scenario

SEED = 1600
N_SCENES = 30
BINS = ((0, 60), (60, 120), (120, 150), (150, 170), (170, 180), (180, 180))  # deg
SHAPES = ((3, 0), (1, 2))  # (spheres, points), alternating every len(BINS) scenes
SETTINGS = {"collocation": 20, "dense_samples": 401, "max_iter": 100, "max_refinements": 2,
            "max_cpu_time": 600.0}
LIMIT_SHARE = 0.25  # a plan taking this share of max_cpu_time may have met a time limit
SAMPLES = 10_001
OBJECTIVE_REL = 1e-4
# Oracle against planner floats (units of docs/design.md §5: px, deg, length).
TOL = {"fov": 1e-6, "occlusion": 1e-6, "depth": 1e-9, "collision": 1e-9, "visibility": 1e-9}
MODES = ("adaptive", "uniform")


def scene(k: int):
    """Generated scene k (seeded): rotation in BINS[k % 6], entities SHAPES[k // 6 % 2]."""
    ns, npt = SHAPES[k // len(BINS) % len(SHAPES)]
    return generate_scenario(ns, npt, 0, SEED + k, rotation_deg=BINS[k % len(BINS)])


def oracle(sc, plan, x=None) -> dict:
    """plan_oracle.plan_shortfall of the plan (x: other coefficients on its pivot) on SAMPLES w."""
    return plan_shortfall(sc, plan, planner.END_RAMP, SAMPLES, x)


def violated(shortfall: dict) -> bool:
    """Whether an oracle result has a margin below its requirement by more than TOL."""
    return any(not v >= -TOL[kind] for kind, v in shortfall.items())


def compare(k: int, settings: dict = SETTINGS, straight_line: bool = False) -> dict:
    """Scene k planned by both transcriptions (true poses, plan only) with `settings`, each
    success checked by the oracle; 'rel': relative objective gap where both succeed;
    'detour': the oracle rejects the straight line (so the optimum is not that line)."""
    sc = scene(k)
    problem = planner.problem_from_scenario(sc, sc.initial, sc.desired)
    turn = np.degrees(Rotation.from_matrix(sc.initial.R.T @ sc.desired.R).magnitude())
    out = {"scene": k, "seed": SEED + k, "turn_deg": float(turn), "scenario": sc,
           "entities": len(sc.target.radii), "max_cpu_time": settings["max_cpu_time"]}
    for mode in MODES:
        cfg = replace(problem.config, transcription=mode, **settings)
        t0 = time.perf_counter()
        plan = out[mode] = planner.plan_path(replace(problem, config=cfg), straight_line=straight_line)
        out[f"{mode}_wall_s"] = time.perf_counter() - t0
        out[f"{mode}_oracle"] = oracle(sc, plan) if plan.success else None
    a, u = out["adaptive"], out["uniform"]
    both = a.success and u.success
    out["rel"] = abs(a.objective - u.objective) / max(abs(u.objective), 1e-12) if both else None
    out["detour"] = both and violated(oracle(sc, a, np.zeros_like(a.x)))
    return out


def problems(res: dict) -> dict:
    """What is wrong with one scene's pair of plans, by kind: 'optimum' (different local
    optima), 'oracle' (a success the oracle or the dense check rejects), 'limit' (a plan came
    near the time limit, so its verdict may depend on the machine)."""
    out = {"optimum": [], "oracle": [], "limit": []}
    if res["rel"] is not None and not res["rel"] <= OBJECTIVE_REL:
        out["optimum"].append(f"objectives differ: adaptive {res['adaptive'].objective:.7g}, "
                              f"uniform {res['uniform'].objective:.7g} (rel {res['rel']:.2e} > "
                              f"{OBJECTIVE_REL:g})")
    for mode in MODES:
        plan = res[mode]
        if res[f"{mode}_wall_s"] > LIMIT_SHARE * res["max_cpu_time"]:
            out["limit"].append(f"{mode} took {res[f'{mode}_wall_s']:.0f} s of a "
                                f"{res['max_cpu_time']:g} s limit")
        if not plan.success:
            continue
        if not plan.dense_check.satisfied:
            out["oracle"].append(f"{mode} success without a satisfied dense check")
        for kind, v in res[f"{mode}_oracle"].items():
            if not v >= -TOL[kind]:
                out["oracle"].append(f"{mode} success, but the {SAMPLES}-sample oracle finds "
                                     f"{kind} {v:.3g} below the requirement")
    return out


def describe(res: dict) -> str:
    """One table line: scene, entities, turn, each mode's status and objective, rel, oracle."""
    a, u = res["adaptive"], res["uniform"]
    orc = min(res["adaptive_oracle"].values()) if a.success else float("nan")
    rel = res["rel"] if res["rel"] is not None else float("nan")
    tr = a.transcription
    return (f"{res['scene']:>5} {res['entities']:>2} {res['turn_deg']:6.1f} {a.status[:9]:>9} "
            f"{a.objective:12.6g} {u.status[:9]:>9} {u.objective:12.6g} {rel:9.2e} {orc:9.3g} "
            f"{'yes' if res['detour'] else 'no':>6} {tr.get('rounds', 0):>6} {tr.get('pairs', 0):>6} "
            f"{res['adaptive_wall_s']:6.2f} {res['uniform_wall_s']:6.2f}")


HEADER = (f"{'scene':>5} {'n':>2} {'turn':>6} {'adaptive':>22} {'uniform':>22} {'rel':>9} "
          f"{'oracle':>9} {'detour':>6} {'rounds':>6} {'pairs':>6} {'t_ad':>6} {'t_un':>6}")
