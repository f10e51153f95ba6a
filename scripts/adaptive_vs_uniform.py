"""Adaptive (exchange) against uniform transcription on 30 generated scenes, 0-180 deg (issue #16).

The scenes come from vsplan.generate (what `vsplan generate --rotation-deg LO HI` writes): 3-5
entities (spheres and points), no obstacle, five scenes in each 30 deg bin of the initial
rotation from 0 to 180 deg. Each is planned twice from the true poses (plan only), with
planner.transcription adaptive and uniform, each within --time-limit (planner.max_cpu_time; a
plan out of time fails and drops out of the comparison). Where both succeed they should reach
the same local optimum (objective rel 1e-4); every success of either must pass an oracle on
10,001 samples of w that uses only the formulas of tests/ (the path formula with SciPy's
rotations, tangent-ray pixel extremes checked against oracles.sphere_pixel_extremes, plain
cone angles, depths, camera-sphere distances), never vsplan.constraints.

    python scripts/adaptive_vs_uniform.py [--scenes 30] [--time-limit 10]

prints one line per scene and a summary; exit 1 on a disagreement or a false success.
(A test until a scene with two local optima turned up, docs/performance.md: the comparison
fails on the current planner, and it takes 5-6 min at load 5.)
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the oracles
from oracles import sphere_pixel_extremes  # noqa: E402
from plan_oracle import compose, cone_gap_deg, in_frame  # noqa: E402
from vsplan import planner  # noqa: E402
from vsplan.generate import generate_scenario  # noqa: E402

N_SCENES = 30
BINS = ((0, 30), (30, 60), (60, 90), (90, 120), (120, 150), (150, 180))  # deg, 5 scenes each
SHAPES = ((3, 0), (3, 1), (4, 0), (3, 2), (4, 1))  # (spheres, points)
SEED = 1600
SAMPLES = 10_001
OBJECTIVE_REL = 1e-4
# Oracle against planner floats (units of docs/design.md §5: px, deg, length).
TOL = {"fov": 1e-6, "occlusion": 1e-6, "depth": 1e-9, "collision": 1e-9}


def scene(k: int):
    """Generated scene k (seeded): rotation in BINS[k % 6], entities SHAPES[k // 6]."""
    ns, npt = SHAPES[k // len(BINS) % len(SHAPES)]
    return generate_scenario(ns, npt, 0, SEED + k, rotation_deg=BINS[k % len(BINS)])


def cone_gaps_deg(C: np.ndarray, r: np.ndarray) -> np.ndarray:
    """plan_oracle.cone_gap_deg of every entity pair, vectorised: C (m, n, 3), r (n,) ->
    (m, n (n - 1) / 2) in the order (0, 1), (0, 2), ..., (1, 2), ..."""
    i, j = np.triu_indices(len(r), 1)
    a, b = C[:, i], C[:, j]
    na, nb = np.linalg.norm(a, axis=2), np.linalg.norm(b, axis=2)
    ang = np.arctan2(np.linalg.norm(np.cross(a, b), axis=2), np.einsum("mkd,mkd->mk", a, b))
    return np.degrees(ang - np.arcsin(np.minimum(r[i] / na, 1.0))
                      - np.arcsin(np.minimum(r[j] / nb, 1.0)))


def pixel_extremes(K, C: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(..., 4) [u_min, u_max, v_min, v_max] of camera-frame balls C (..., 3) with a zero-skew K.

    u = fx X/Z + cx depends on X and Z only, so its extremes over the ball are those over the
    ball's projection on the XZ plane, a disk of the same centre and radius: the two tangent
    rays through the camera centre, at atan2(X, Z) +- asin(r / |(X, Z)|) (likewise v with Y).
    Checked against oracles.sphere_pixel_extremes (limb circle search) in every scene."""
    assert K[0, 1] == 0 and K[1, 0] == 0 and K[2, 0] == 0 and K[2, 1] == 0 and K[2, 2] == 1
    out = []
    for axis, f, c in ((0, K[0, 0], K[0, 2]), (1, K[1, 1], K[1, 2])):
        a = np.arctan2(C[..., axis], C[..., 2])
        b = np.arcsin(r / np.hypot(C[..., axis], C[..., 2]))
        out += [c + f * np.tan(a - b), c + f * np.tan(a + b)]
    return np.stack(out, axis=-1)


def path_poses(plan, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R (m, 3, 3), t (m, 3)) of the planned path in F° from its coefficients, by the formula
    of vsplan.path (R = R_p Cay(q), q = (1 - w) q_0 + w q_f + w (1 - w) sum a_k w^k, t = w t_f
    + w (1 - w) L sum b_k w^k) in numpy, Cay by SciPy (rotation by 2 atan|q| about q)."""
    n_rot, n_trans = plan.degree[0] - 1, plan.degree[1] - 1
    x = np.asarray(plan.x, float)
    a, b = x[:3 * n_rot].reshape(n_rot, 3), x[3 * n_rot:3 * (n_rot + n_trans)].reshape(n_trans, 3)
    pv, W = plan.pivot, w[:, None]
    poly = lambda c: sum(ck * W**k for k, ck in enumerate(c)) if len(c) else 0 * W  # noqa: E731
    q = (1 - W) * pv.q_0 + W * pv.q_f + W * (1 - W) * poly(a)
    t = W * plan.problem.end.t + W * (1 - W) * plan.length * poly(b)
    n = np.linalg.norm(q, axis=1, keepdims=True)
    rotvec = np.where(n > 0, 2 * np.arctan(n) * q / np.where(n > 0, n, 1), 0.0)
    return pv.R @ Rotation.from_rotvec(rotvec).as_matrix(), t


def oracle_slack(sc, plan, samples: int = SAMPLES) -> dict:
    """Worst margin minus requirement per kind over `samples` w of the plan (true poses,
    K_estimated as planned). Near an end whose own margin (by the oracle) is below the
    requirement, the requirement ramps from that margin over planner.END_RAMP of w
    (planner.end_margins: ramp). Also checks the path and pixel formulas on a subsample."""
    m, K = sc.planner.margins, sc.camera.K_estimated
    w = np.linspace(0.0, 1.0, samples)
    R, t = path_poses(plan, w)
    for k in range(0, samples, samples // 10):
        p = plan.pose(w[k])
        assert np.allclose(R[k], p.R, atol=1e-9) and np.allclose(t[k], p.t, atol=1e-9), w[k]
    R_w, t_w = sc.initial.R @ R, t @ sc.initial.R.T + sc.initial.t  # F° -> world
    C_w, r = sc.target.centers, sc.target.radii
    ns = len(sc.target.spheres)
    C = np.einsum("mji,mnj->mni", R_w, C_w[None] - t_w[:, None, :])  # R^T (P - t) per sample
    k = samples // 2
    assert np.allclose(C[k], in_frame(*compose(sc.initial.R, sc.initial.t, R[k], t[k]), C_w),
                       atol=1e-9)
    h0 = np.clip(1 - w / planner.END_RAMP, 0, None)[:, None]
    h1 = np.clip(1 - (1 - w) / planner.END_RAMP, 0, None)[:, None]

    def worst(values, need):
        req = need + (np.minimum(need, values[0]) - need) * h0 + (np.minimum(need, values[-1]) - need) * h1
        return float(np.min(values - req))

    out = {"depth": worst(C[:, :, 2] - r, m.depth)}
    e = pixel_extremes(K, C, r)
    sub = C[::100].reshape(-1, 3)
    ref = sphere_pixel_extremes(K, sub, np.tile(np.maximum(r, 1e-12), len(C[::100])))
    assert np.allclose(e[::100].reshape(-1, 4), ref, atol=1e-6, rtol=0)
    px = np.concatenate([e[..., 0], sc.camera.width - e[..., 1], e[..., 2],
                         sc.camera.height - e[..., 3]], axis=1)
    out["fov"] = worst(px, m.image_px)
    out["occlusion"] = worst(cone_gaps_deg(C, r), m.occlusion_deg)
    out["collision"] = worst(np.linalg.norm(C[:, :ns], axis=2) - r[:ns], m.clearance)
    return out


def compare(k: int, time_limit: float) -> dict:
    """Adaptive and uniform plans of scene k, the relative objective gap, the oracle's slack."""
    sc = scene(k)
    problem = planner.problem_from_scenario(sc, sc.initial, sc.desired)
    turn = np.degrees(Rotation.from_matrix(sc.initial.R.T @ sc.desired.R).magnitude())
    out = {"scene": k, "turn_deg": float(turn), "entities": len(sc.target.radii)}
    for mode in ("adaptive", "uniform"):
        t0 = time.perf_counter()
        cfg = replace(problem.config, transcription=mode, max_cpu_time=time_limit)
        plan = out[mode] = planner.plan_path(replace(problem, config=cfg))
        out[f"{mode}_wall_s"] = time.perf_counter() - t0
        out[f"{mode}_oracle"] = oracle_slack(sc, plan) if plan.success else None
    a, u = out["adaptive"], out["uniform"]
    out["rel"] = (abs(a.objective - u.objective) / max(abs(u.objective), 1e-12)
                  if a.success and u.success else None)
    return out


def check_cone_gaps() -> None:
    """cone_gaps_deg is plan_oracle.cone_gap_deg, vectorised."""
    rng = np.random.default_rng(0)
    C = rng.normal(size=(3, 4, 3)) + [0, 0, 10]
    r = np.array([1.0, 0.5, 0.0, 2.0])
    i, j = np.triu_indices(4, 1)
    want = [[cone_gap_deg(c[a], r[a], c[b], r[b]) for a, b in zip(i, j)] for c in C]
    assert np.allclose(cone_gaps_deg(C, r), want, rtol=0, atol=1e-12)


def problems(res: dict) -> list[str]:
    """What is wrong with one scene's pair of plans (empty: nothing)."""
    out = []
    if res["rel"] is not None and not res["rel"] <= OBJECTIVE_REL:
        out.append(f"objectives differ: adaptive {res['adaptive'].objective:.7g}, uniform "
                   f"{res['uniform'].objective:.7g} (rel {res['rel']:.2e} > {OBJECTIVE_REL:g})")
    for mode in ("adaptive", "uniform"):
        if res[mode].success:
            if not res[mode].dense_check.satisfied:
                out.append(f"{mode} success without a satisfied dense check")
            for kind, v in res[f"{mode}_oracle"].items():
                if not v >= -TOL[kind]:
                    out.append(f"{mode} success, but the oracle finds {kind} {v:.3g} below "
                               "the requirement")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=N_SCENES)
    ap.add_argument("--time-limit", type=float, default=10.0,
                    help="planner.max_cpu_time of each plan (s)")
    args = ap.parse_args(argv)
    check_cone_gaps()
    print(f"{'scene':>5} {'n':>2} {'turn':>6} {'adaptive':>22} {'uniform':>22} {'rel':>9} "
          f"{'oracle':>9} {'rounds':>6} {'pairs':>6} {'t_ad':>6} {'t_un':>6}")
    bad, solved = [], []
    for k in range(args.scenes):
        res = compare(k, args.time_limit)
        a, u = res["adaptive"], res["uniform"]
        tr = a.transcription
        orc = min(res["adaptive_oracle"].values()) if a.success else float("nan")
        rel = res["rel"] if res["rel"] is not None else float("nan")
        wrong = problems(res)
        bad += [(k, w) for w in wrong]
        if res["rel"] is not None and not u.starts.get("straight_line"):
            solved.append(k)
        print(f"{k:>5} {res['entities']:>2} {res['turn_deg']:6.1f} {a.status[:9]:>9} "
              f"{a.objective:12.6g} {u.status[:9]:>9} {u.objective:12.6g} {rel:9.2e} {orc:9.3g} "
              f"{tr.get('rounds', 0):>6} {tr.get('pairs', 0):>6} {res['adaptive_wall_s']:6.2f} "
              f"{res['uniform_wall_s']:6.2f}" + ("  <- " + "; ".join(wrong) if wrong else ""),
              flush=True)
    print(f"\nboth succeed after a solve (no straight line): {len(solved)} scenes {solved}")
    for k, w in bad:
        print(f"scene {k} (seed {SEED + k}): {w}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
