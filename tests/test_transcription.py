"""Adaptive (exchange) transcription against the uniform one and an independent dense oracle.

On generated scenes with rotations up to 180 deg (vsplan.generate, four spheres, no obstacle):
where both transcriptions succeed they reach the same local optimum (objective rel 1e-4), and
an adaptive success passes an oracle on >= 10,000 samples of w: exact sphere pixel extremes
(tests/oracles.sphere_pixel_extremes), plain cone angles, depths and camera-sphere distances,
the path moved into the world by our own transforms. CI runs CI_SCENES scenes; the issue's
>= 30 run with `python tests/test_transcription.py --scenes 30` (prints a table).
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from oracles import sphere_pixel_extremes
from plan_oracle import compose, cone_gap_deg, in_frame
from vsplan import planner, transcription
from vsplan.generate import generate_scenario

CI_SCENES = 5
SAMPLES = 10_001
OBJECTIVE_REL = 1e-4
TOL = {"fov": 1e-6, "occlusion": 1e-6, "depth": 1e-9, "collision": 1e-9}  # oracle vs planner floats


def scene(k: int):
    """Generated scene k: 4 spheres, no obstacle, rotation 0-180 deg (seeded)."""
    return generate_scenario(4, 0, 0, 1600 + k, rotation_deg=(0.0, 180.0))


def oracle_worst(sc, plan, samples: int = SAMPLES) -> dict:
    """Worst margin minus requirement per kind over `samples` w, by the oracles (true poses,
    K_estimated, the planner's ramped requirement near ends whose margin is below it)."""
    m = sc.planner.margins
    w = np.linspace(0.0, 1.0, samples)
    poses = [plan.pose(x) for x in w]
    C_w, r = sc.target.centers, sc.target.radii
    n = len(r)
    C = np.array([in_frame(*compose(sc.initial.R, sc.initial.t, p.R, p.t), C_w) for p in poses])
    def worst(kind, values, need):
        """values (n_w, n_rows): min over w of value - requirement, relieved near an end whose
        own value is below it (planner.end_margins: ramp), from the oracle's end values."""
        v0, v1 = values[0], values[-1]
        h0 = np.clip(1 - w / planner.END_RAMP, 0, None)[:, None]
        h1 = np.clip(1 - (1 - w) / planner.END_RAMP, 0, None)[:, None]
        req = need + (np.minimum(need, v0) - need) * h0 + (np.minimum(need, v1) - need) * h1
        return float(np.min(values - req))

    out = {"depth": worst("depth", C[:, :, 2] - r, m.depth)}
    e = sphere_pixel_extremes(sc.camera.K_estimated, C.reshape(-1, 3), np.tile(r, samples))
    e = e.reshape(samples, n, 4)
    W, H = sc.camera.width, sc.camera.height
    px = np.concatenate([e[:, :, 0], W - e[:, :, 1], e[:, :, 2], H - e[:, :, 3]], axis=1)
    out["fov"] = worst("fov", px, m.image_px)
    gaps = np.array([[cone_gap_deg(c[i], r[i], c[j], r[j]) for i in range(n) for j in range(i + 1, n)]
                     for c in C])
    out["occlusion"] = worst("occlusion", gaps, m.occlusion_deg)
    out["collision"] = worst("collision", np.linalg.norm(C, axis=2) - r, m.clearance)
    return out


def compare(k: int) -> dict:
    """Adaptive and uniform plans of scene k, their objectives and the adaptive oracle check."""
    sc = scene(k)
    problem = planner.problem_from_scenario(sc, sc.initial, sc.desired)
    out = {"scene": k, "turn_deg": float(np.degrees(np.linalg.norm(
        Rotation.from_matrix(problem.end.R).as_rotvec())))}
    for mode in ("adaptive", "uniform"):
        t0 = time.perf_counter()
        plan = planner.plan_path(replace(problem, config=replace(problem.config, transcription=mode)))
        out[mode] = plan
        out[f"{mode}_wall_s"] = time.perf_counter() - t0
    a, u = out["adaptive"], out["uniform"]
    out["rel"] = abs(a.objective - u.objective) / abs(u.objective) if a.success and u.success else None
    out["oracle"] = oracle_worst(sc, a) if a.success else None
    return out


def check(res: dict) -> None:
    a = res["adaptive"]
    if res["rel"] is not None:
        assert res["rel"] <= OBJECTIVE_REL, (res["scene"], a.objective, res["uniform"].objective)
    if a.success:
        for kind, v in res["oracle"].items():
            assert v >= -TOL[kind], (res["scene"], kind, v)
        tr = a.transcription
        assert tr["mode"] == "adaptive"
        assert (tr["rounds"] >= 1 and tr["pairs"] > 0) or a.starts.get("straight_line")


@pytest.mark.parametrize("k", range(CI_SCENES))
def test_adaptive_matches_uniform_and_passes_the_dense_oracle(k, record_error):
    res = compare(k)
    check(res)
    if res["rel"] is not None:
        record_error("adaptive vs uniform objective (rel)", res["rel"])
    if res["oracle"] is not None:
        record_error("adaptive plan vs 10,001-sample oracle (worst margin - required)",
                     -min(0.0, min(res["oracle"].values())))


def test_local_minima_are_found_row_by_row():
    """transcription.local_minima: interior strict minima below the threshold, per row."""
    w = np.linspace(0, 1, 101)
    slack = np.vstack([np.cos(6 * np.pi * w), w * 0 + 1.0, (w - 0.3) ** 2 - 0.01])
    got = transcription.local_minima(slack, np.array([0.0, 0.0, 0.0]))
    assert sorted(got) == [(0, 17), (0, 50), (0, 83), (2, 30)]
    sel = transcription.add_pairs(transcription.cover(3, 2), [(2, 0.3), (0, 0.5)])
    assert sel.w == (1 / 3, 0.3, 0.5, 2 / 3) or np.allclose(sel.w, (0.3, 1 / 3, 0.5, 2 / 3))
    assert sel.pairs == 3 + 3 + 2


def main(argv) -> int:
    n = int(argv[argv.index("--scenes") + 1]) if "--scenes" in argv else 30
    first = int(argv[argv.index("--first") + 1]) if "--first" in argv else 0
    print(f"{'scene':>5} {'turn':>6} {'adaptive':>22} {'uniform':>22} {'rel':>9} {'oracle':>9} "
          f"{'rounds':>6} {'pairs':>6} {'t_ad':>6} {'t_un':>6}")
    bad = 0
    for k in range(first, n):
        res = compare(k)
        a, u = res["adaptive"], res["uniform"]
        try:
            check(res)
            verdict = ""
        except AssertionError as exc:
            bad += 1
            verdict = f"  FAIL {exc}"
        tr = a.transcription
        orc = min(res["oracle"].values()) if res["oracle"] else float("nan")
        rel = res["rel"] if res["rel"] is not None else float("nan")
        print(f"{k:>5} {res['turn_deg']:6.1f} {a.status[:9]:>9} {a.objective:12.6g} "
              f"{u.status[:9]:>9} {u.objective:12.6g} {rel:9.2e} {orc:9.3g} "
              f"{tr.get('rounds', 0):>6} {tr.get('pairs', 0):>6} {res['adaptive_wall_s']:6.2f} "
              f"{res['uniform_wall_s']:6.2f}{verdict}", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
