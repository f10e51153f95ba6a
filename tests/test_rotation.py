"""Every rotation up to 180 deg, and end poses inside a required margin (issue #16).

Plans, executed and baseline trajectories are judged by the oracles of tests/ (ray-cast
silhouettes and exact pixel extremes through tests/plan_oracle.check_image, plain cone angles,
rigid transforms written out, SciPy's rotations), never by vsplan.constraints; the plans of
the 180 deg turn, the fly-around and the start inside a margin also by the exact formulas on
10,001 samples of w (tests/plan_oracle.plan_shortfall, the end-margin ramp included). The 180
deg turn about the optical axis goes through `vsplan solve` (pipeline API) once per module.
"""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from plan_oracle import check_image, compose, cone_gap_deg, in_frame, paper_scene, plan_shortfall
from vsplan import pipeline, planner
from vsplan.geometry import Pose
from vsplan.path import geodesic_pivot
from vsplan.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
TURN = ROOT / "scenarios" / "turn_180_optical_axis.yaml"
W_ORACLE = np.linspace(0.0, 1.0, 64)
DENSE = 10_001  # samples of w of the exact-formula oracle (plan_oracle.plan_shortfall)
# Oracle against the planner's floats (px, deg, length); the planner checks 2001 samples.
DENSE_TOL = {"fov": 1e-6, "occlusion": 1e-6, "depth": 1e-9, "collision": 1e-9}


def _dense_clean(believed, plan, record_error, what: str) -> dict:
    """Assert the plan keeps every margin (its ramp near an end below a requirement included)
    on DENSE samples of w by the exact formulas, for the scene as the planner believed it."""
    got = plan_shortfall(believed, plan, planner.END_RAMP, DENSE)
    for kind, v in got.items():
        assert v >= -DENSE_TOL[kind], (what, kind, v)
    record_error(f"{what}: {DENSE}-sample oracle, requirement - margin (worst kind)",
                 max(-v for v in got.values()))
    return got


def _image_margins(sc, K, poses) -> dict:
    """Oracle minima over world poses (R, t): fov (exact px, raster px), occlusion (deg), depth."""
    tgt = sc.target
    C_w, r = tgt.centers, tgt.radii
    out = {"fov": np.inf, "fov_raster": np.inf, "occlusion": np.inf, "depth": np.inf}
    for R, t in poses:
        C = in_frame(R, t, C_w)
        out["depth"] = min(out["depth"], float(np.min(C[:, 2] - r)))
        chk = check_image(K, sc.camera.width, sc.camera.height, C, r, np.zeros((0, 3)))
        out["fov"] = min(out["fov"], float(chk.sphere_exact_margin.min()))
        out["fov_raster"] = min(out["fov_raster"], float(chk.sphere_raster_margin.min()))
        out["shared_pixels"] = out.get("shared_pixels", 0) + sum(chk.shared_pixels.values())
        for i in range(len(C)):
            for j in range(i + 1, len(C)):
                out["occlusion"] = min(out["occlusion"], cone_gap_deg(C[i], r[i], C[j], r[j]))
    return out


def _csv_poses(path: Path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    poses = [(np.array([float(r[f"r{i}{j}"]) for i in (1, 2, 3) for j in (1, 2, 3)]).reshape(3, 3),
              np.array([float(r[k]) for k in ("tx", "ty", "tz")])) for r in rows]
    return rows, poses


# --- the pivot -------------------------------------------------------------------------------------

@pytest.mark.parametrize("deg", [0.0, 30.0, 120.0, 176.0, 180.0])
def test_pivot_halfway_keeps_both_cayley_ends_within_one(deg, record_error):
    """R_p Cay(q_0) = I and R_p Cay(q_f) = R_f (by SciPy's rotations), |q| = tan(theta/4) <= 1,
    and the other way round turns by 360 - theta about the opposite axis."""
    rng = np.random.default_rng(int(deg))
    worst = 0.0
    for _ in range(20):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        R_f = Rotation.from_rotvec(np.radians(deg) * u).as_matrix()
        for long_way in (False, True):
            pv = geodesic_pivot(R_f, long_way)

            def cay(q):  # SciPy: Cayley (Gibbs) vector q = tan(theta/2) u
                n = np.linalg.norm(q)
                return np.eye(3) if n == 0 else Rotation.from_rotvec(2 * np.arctan(n) * q / n).as_matrix()

            worst = max(worst, np.abs(pv.R @ cay(pv.q_0) - np.eye(3)).max(),
                        np.abs(pv.R @ cay(pv.q_f) - R_f).max())
            theta = 360.0 - deg if long_way else deg
            assert pv.turn_deg == pytest.approx(theta, abs=1e-9)
            assert np.linalg.norm(pv.q_f) == pytest.approx(np.tan(np.radians(theta) / 4), rel=1e-12)
            if not long_way:
                assert np.linalg.norm(pv.q_0) <= 1 + 1e-12
    record_error("pivot ends vs SciPy rotations", worst)
    assert worst < 1e-12


# --- the 180 deg turn about the optical axis, end to end ----------------------------------------------

@pytest.fixture(scope="module")
def turn(tmp_path_factory):
    out = tmp_path_factory.mktemp("turn180")
    result = pipeline.solve(TURN, out, progress=None)
    return {"result": result, "out": out, "scene": load_scenario(TURN)}


def test_turn_about_the_optical_axis_plans_tracks_and_rechecks_clean(turn, record_error):
    """Plan, execution and their margins re-checked by ray casting with K_estimated (plan, in
    the estimated frame), the plan also by exact formulas on 10,001 samples of w with the
    estimate's poses and K (what it was planned for), and the execution with the true K in
    the world."""
    res, sc = turn["result"], turn["scene"]
    assert res.status == "success", res.reason
    plan = res.plan
    assert plan.success and plan.dense_check.satisfied
    # the estimate's K (est.K, or the scenario's K_estimated when nothing was refined), not
    # the planner's own copy: a wrong K handed to the planner must not pass the re-check
    K_believed = sc.camera.K_estimated if res.estimate.K is None else res.estimate.K
    believed = replace(sc, initial=res.estimate.initial, desired=res.estimate.desired,
                       camera=replace(sc.camera, K_estimated=np.asarray(K_believed, float)))
    _dense_clean(believed, plan, record_error, "180 deg turn plan")
    turn_deg = np.degrees(np.linalg.norm(Rotation.from_matrix(plan.problem.end.R).as_rotvec()))
    assert turn_deg > 170.0  # the estimate of a 180 deg turn
    assert plan.pivot.turn_deg == pytest.approx(turn_deg, abs=1e-6) or plan.pivot.long_way
    m = sc.planner.margins
    est = res.estimate
    planned = [compose(est.initial.R, est.initial.t, plan.pose(w).R, plan.pose(w).t) for w in W_ORACLE]
    got = _image_margins(sc, sc.camera.K_estimated, planned)
    assert got["fov"] >= m.image_px - 0.05 and got["fov_raster"] >= m.image_px
    assert got["occlusion"] >= m.occlusion_deg - 1e-3 and got["depth"] > 0
    assert got["shared_pixels"] == 0
    # Executed: every 10th recorded step, true K.
    _, poses = _csv_poses(turn["out"] / "tracking.csv")
    ex = _image_margins(sc, sc.camera.K, poses[::10])
    assert ex["fov_raster"] > 0 and ex["occlusion"] > 0 and ex["depth"] > 0
    assert ex["shared_pixels"] == 0
    # The plan turns the camera: the rotation about the optical axis at w = 1/2 is ~90 deg.
    R_mid = planned[len(W_ORACLE) // 2][0]
    assert 60.0 < np.degrees(np.linalg.norm(Rotation.from_matrix(sc.initial.R.T @ R_mid).as_rotvec())) < 120.0


def test_turn_result_names_the_pivot_and_plan_csv_r_columns_are_the_pose(turn):
    res = turn["result"]
    js = res.to_dict()["plan"]
    assert js["pivot"]["turn_deg"] > 170.0 and len(js["pivot"]["R"]) == 3
    rows, poses = _csv_poses(turn["out"] / "plan.csv")
    plan = res.plan
    R_p = np.array(js["pivot"]["R"])
    for row, (R, t) in list(zip(rows, poses))[::20]:
        w = float(row["w"])
        q = np.array([float(row[k]) for k in ("qx", "qy", "qz")])
        n = np.linalg.norm(q)
        Rq = np.eye(3) if n == 0 else Rotation.from_rotvec(2 * np.arctan(n) * q / n).as_matrix()
        assert np.allclose(R_p @ Rq, R, atol=1e-9)  # q is relative to the pivot
        assert np.allclose(R, plan.pose(w).R, atol=1e-12) and n <= 1.0 + 1e-9


def test_plain_ibvs_baseline_fails_on_the_turn_about_the_optical_axis(turn):
    """Chaumette's case: the baseline's camera retreats along its optical axis (the centroids
    head straight through the image centre) and loses features; the result says so."""
    res, sc = turn["result"], turn["scene"]
    base = res.baseline
    assert not base.success and base.lost is not None, base.reason
    rows, poses = _csv_poses(turn["out"] / "baseline.csv")
    z0 = sc.initial.R[:, 2]
    retreat = max(-(t - sc.initial.t) @ z0 for _, t in poses)
    turned = max(np.degrees(np.linalg.norm(Rotation.from_matrix(sc.initial.R.T @ R).as_rotvec()))
                 for R, _ in poses)
    print(f"\nbaseline on the 180 deg turn: retreat {retreat:.1f} mm along the optical axis, "
          f"turned at most {turned:.1f} deg, {base.reason}")
    assert retreat > 10.0  # mm, the target is 30 mm away
    js = res.to_dict()["baseline"]
    assert js["lost"] is not None and not js["success"]


# --- end poses inside a required margin ----------------------------------------------------------------

def _gap_min(sc, t) -> float:
    C = sc.target.centers - t  # cone angles do not depend on the camera's rotation
    r = sc.target.radii
    return min(cone_gap_deg(C[i], r[i], C[j], r[j]) for i in range(len(C)) for j in range(i + 1, len(C)))


def _start_inside_occlusion_margin(gap_deg: float = 0.5, **planner_cfg):
    """§4.2 with the start camera moved towards the line through sphere[0] and sphere[1] until
    their viewing cones are gap_deg apart (bisection on the oracle's cone gap), below the
    scene's 0.8 deg."""
    sc, _ = paper_scene("paper_three_spheres")
    c0, c1, t0 = sc.target.centers[0], sc.target.centers[1], sc.initial.t
    u = (c1 - c0) / np.linalg.norm(c1 - c0)
    d = c0 + ((t0 - c0) @ u) * u - t0  # to the nearest point of that line
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _gap_min(sc, t0 + mid * d) > gap_deg else (lo, mid)
    sc = replace(sc, initial=Pose(sc.initial.R, t0 + lo * d), planner=replace(sc.planner, **planner_cfg))
    return sc, planner.problem_from_scenario(sc, sc.initial, sc.desired)


def test_start_inside_the_occlusion_margin_plans_and_strict_refuses(record_error):
    sc, problem = _start_inside_occlusion_margin()
    m = sc.planner.margins
    C0 = in_frame(sc.initial.R, sc.initial.t, sc.target.centers)
    r = sc.target.radii
    gaps = [cone_gap_deg(C0[i], r[i], C0[j], r[j]) for i in range(3) for j in range(i + 1, 3)]
    assert 0 < min(gaps) < m.occlusion_deg  # inside the margin, not overlapping

    plan = planner.plan_path(problem)
    assert plan.success, plan.message
    assert "ramps" in plan.message and plan.end_margins["mode"] == "ramp"
    relaxed = plan.end_margins["relaxed"]
    assert relaxed and all(v["end"] == "start" for v in relaxed)
    assert any(v["kind"] == "occlusion" and v["value"] == pytest.approx(min(gaps), abs=1e-6)
               for v in relaxed)
    # Oracle: the hard limit everywhere, the full requirement away from the start.
    for w in np.linspace(0, 1, 201):
        p = plan.pose(w)
        R, t = compose(sc.initial.R, sc.initial.t, p.R, p.t)
        C = in_frame(R, t, sc.target.centers)
        gap = min(cone_gap_deg(C[i], r[i], C[j], r[j]) for i in range(3) for j in range(i + 1, 3))
        assert gap >= -1e-9
        if w >= planner.END_RAMP:
            assert gap >= m.occlusion_deg - 1e-3, (w, gap)

    # Every kind on 10,001 samples, the ramp itself included: within END_RAMP of the start the
    # requirement is the start's own margin ramping linearly to the full one.
    _dense_clean(sc, plan, record_error, "start inside the occlusion margin")

    strict = planner.plan_path(replace(problem, config=replace(problem.config, end_margins="strict")))
    assert strict.status == "infeasible" and "boundary" in strict.message
    assert "occlusion" in strict.message and strict.solver_status == "not_run"


def test_plan_solve_time_counts_every_solve():
    """solve_time_s is the sum of the solver calls the plan made (counted by wrapping the
    solver entry), build and dense-check times are reported beside it."""
    sc, problem = _start_inside_occlusion_margin(collocation=8, max_refinements=3)
    calls = []
    orig = planner._solve_once

    def counted(*args, **kwargs):
        a = orig(*args, **kwargs)
        calls.append(a.solve_time_s)
        return a

    planner._solve_once = counted
    try:
        plan = planner.plan_path(problem)
    finally:
        planner._solve_once = orig
    assert len(calls) >= 2  # a coarse grid dips between points: refinement solves
    assert plan.solve_time_s == pytest.approx(sum(calls), rel=1e-9)
    d = plan.to_dict()
    assert d["build_time_s"] > 0 and d["dense_check_time_s"] > 0


# --- the 180 deg fly-around ------------------------------------------------------------------------

def test_fly_around_plans_tracks_and_rechecks_clean(record_error):
    """The camera starts behind the target looking back and ends in front of it: planned
    from the true poses (the estimate's own error is estimation's business), tracked in the
    true scene, both re-checked by ray casting; the straight line is blocked, so a detour."""
    from vsplan.servo import desired_features, track_plan

    sc = load_scenario(ROOT / "scenarios" / "fly_around_180.yaml")
    problem = planner.problem_from_scenario(sc, sc.initial, sc.desired)
    plan = planner.plan_path(problem)
    assert plan.success and plan.dense_check.satisfied, plan.message
    assert plan.starts.get("straight_line") is None and len(plan.starts["turns_deg"]) == 2
    _dense_clean(sc, plan, record_error, "180 deg fly-around plan")
    m = sc.planner.margins
    planned = [compose(sc.initial.R, sc.initial.t, plan.pose(w).R, plan.pose(w).t) for w in W_ORACLE]
    got = _image_margins(sc, sc.camera.K_estimated, planned)
    assert got["fov"] >= m.image_px - 0.05 and got["fov_raster"] >= m.image_px
    assert got["occlusion"] >= m.occlusion_deg - 1e-3 and got["shared_pixels"] == 0
    # The camera goes round: its centre stays clear of every sphere by the clearance.
    centres = np.array([t for _, t in planned])
    d = np.linalg.norm(centres[:, None, :] - sc.target.centers[None], axis=2) - sc.target.radii
    assert d.min() >= m.clearance - 1e-3
    run = track_plan(sc, plan, desired_features(sc, rng_or_seed=0), rng_or_seed=1)
    assert run.success and not run.violations, run.reason
    ex = _image_margins(sc, sc.camera.K, [(run.pose(k).R, run.pose(k).t)
                                          for k in range(0, run.steps, 10)])
    assert ex["fov_raster"] > 0 and ex["occlusion"] > 0 and ex["shared_pixels"] == 0
