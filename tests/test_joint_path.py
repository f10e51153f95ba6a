"""Joint-space planning (vsplan.joint_path, issue #15): on the two shipped robot scenes the
free-camera plan breaks a joint limit or the reach and the joint-aware plan does not.

The joint plan is re-checked without vsplan's kinematics or margins: q(w) evaluated as a numpy
polynomial from the plan's coefficients, limits read from the URDF with plain XML, camera poses
from the published DH tables (tests/robot_oracle.py), the Jacobian by finite differences of the
DH pose, and the image margins by exact pixel extremes (tests/plan_oracle.py).
"""

from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from plan_oracle import compose, dense_shortfall, in_frame, pose_is_clear
from robot_scenes import (paper_sphere_points_ur5_data, paper_three_spheres_panda_data,
                          ur5_short_way_only_data)
from robot_oracle import dh_jacobian, panda_dh, ur5_dh, urdf_limits
from vsplan import arm
from vsplan.planner import plan_scenario, problem_from_scenario
from vsplan.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]
SCENES = {"ur5": ("ur5_three_spheres.yaml", ur5_dh), "panda": ("panda_sphere_points.yaml", panda_dh)}


def limit_arrays(model: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower, upper, velocity) arrays of the revolute joints of a shipped URDF, in file order."""
    return tuple(np.array(v) for v in zip(*urdf_limits(model).values()))


def camera_world(scene, dh, q) -> tuple[np.ndarray, np.ndarray]:
    """Camera pose in the world: base · DH(q) (metres scaled to the scene's unit) · hand_eye."""
    spec = scene.robot
    H = dh(q)
    R, t = compose(spec.base.R, spec.base.t, H[:3, :3], spec.scale * H[:3, 3])
    return compose(R, t, spec.hand_eye.R, spec.hand_eye.t)


def follow_dh(scene, dh, cameras, q0) -> np.ndarray:
    """Joints following world camera poses by Newton steps on the DH model from q0 (each from
    the previous solution): the continuous motion an arm tracking them makes."""
    spec = scene.robot
    Rb, tb = spec.base.R, spec.base.t
    Rh, th = spec.hand_eye.R, spec.hand_eye.t
    Q, q = [], np.asarray(q0, float)
    for R, t in cameras:
        Rf = Rb.T @ R @ Rh.T  # flange in the root frame
        tf = (Rb.T @ (t - tb) - Rf @ th) / spec.scale
        for _ in range(30):
            H = dh(q)
            e = np.concatenate([tf - H[:3, 3], Rotation.from_matrix(Rf @ H[:3, :3].T).as_rotvec()])
            if np.linalg.norm(e) < 1e-12:
                break
            q = q + np.linalg.pinv(dh_jacobian(dh, q)) @ e
        Q.append(q.copy())
    return np.array(Q)


def joint_polynomials(plan, scene) -> list:
    """q(w) = (1 - w) q0 + w q1 + w (1 - w) sum_k a_k w^k as numpy polynomials, per joint."""
    arm_problem = plan.problem.robot
    n, d = arm_problem.shape.n, arm_problem.shape.degree
    a = np.asarray(plan.x[: n * (d - 1)]).reshape(n, d - 1, order="F")
    q0, q1 = np.array(scene.robot.q_initial), np.asarray(plan.q_end)
    return [np.polynomial.Polynomial([q0[k], q1[k] - q0[k]])
            + np.polynomial.Polynomial([0, 1, -1]) * np.polynomial.Polynomial(a[k])
            for k in range(n)]


def recheck(scene, dh, plan, samples: int = 2001) -> dict:
    """Dense independent check of a joint plan; returns its worst margins."""
    spec, arm_problem = scene.robot, plan.problem.robot
    n = arm_problem.shape.n
    w = np.linspace(0, 1, samples)
    polys = joint_polynomials(plan, scene)
    Q = np.array([p(w) for p in polys]).T
    dQ = np.array([p.deriv()(w) for p in polys]).T
    for x in (0.0, 0.37, 1.0):
        assert np.abs(plan.joints(x) - Q[int(round(x * (samples - 1)))]).max() < 1e-12
    assert np.abs(plan.joints(w) - Q).max() < 1e-12  # the vectorised evaluation
    lower, upper, velocity = limit_arrays(dh.__name__.split("_")[0])
    assert len(lower) == n
    lo, hi = lower + spec.joint_margin, upper - spec.joint_margin
    speed = np.abs(dQ) * (scene.control.lambda2 * (1 - w))[:, None]
    out = {"limit": float(min((Q - lo).min(), (hi - Q).min())),
           "speed": float((spec.speed_scale * velocity - speed).min())}
    # the camera: DH pose at q(w) against the planned pose, and the image margins there
    F0R, F0t = camera_world(scene, dh, Q[0])
    assert np.abs(F0R - scene.initial.R).max() < 1e-9
    prob = plan.problem
    m = scene.planner.margins
    assert not plan.end_margins["relaxed"]  # the full requirements hold everywhere
    mu, worst_pose = [], 0.0
    for k in range(0, samples, 10):
        R, t = camera_world(scene, dh, Q[k])
        Rp, tp = compose(scene.initial.R, scene.initial.t, plan.pose(w[k]).R, plan.pose(w[k]).t)
        worst_pose = max(worst_pose, np.abs(R - Rp).max(), np.abs(t - tp).max() / spec.scale)
        Rr, tr = F0R.T @ R, F0R.T @ (t - F0t)  # in the planning frame F° (true poses here)
        C = in_frame(Rr, tr, prob.target.centers)
        assert pose_is_clear(prob.K, prob.width, prob.height, C, prob.target.radii,
                             m.image_px - 1e-6, m.occlusion_deg - 1e-6, m.clearance - 1e-6), w[k]
        J = dh_jacobian(dh, Q[k])
        mu.append(np.sqrt(np.linalg.det(J @ J.T)))
    out["pose"] = worst_pose
    out["manipulability"] = float(min(mu))
    R1, t1 = camera_world(scene, dh, Q[-1])
    out["end"] = max(np.abs(R1 - scene.desired.R).max(),
                     np.abs(t1 - scene.desired.t).max() / spec.scale)
    return out


@lru_cache(maxsize=None)
def planned(name: str):
    """(scene, DH model, free-camera plan, joint plan) of a shipped scene, true poses."""
    file, dh = SCENES[name]
    scene = load_scenario(ROOT / "scenarios" / file)
    free = plan_scenario(scene)
    problem = problem_from_scenario(scene, scene.initial, scene.desired)
    joint = arm.plan_joint_path(scene, problem, free)
    return scene, dh, free, joint


@pytest.fixture(scope="module", params=sorted(SCENES))
def case(request):
    """planned() of each shipped robot scene."""
    return planned(request.param)


def test_free_plan_breaks_the_arm_and_the_joint_plan_does_not(case):
    scene, dh, free, joint = case
    assert free.success and joint.success, joint.message
    assert joint.transcription["mode"] == "adaptive"  # planner.transcription's default
    v = arm.check_plan(scene, free, samples=251)
    assert not v["satisfied"]
    r = recheck(scene, dh, joint)
    assert r["limit"] >= -1e-9 and r["speed"] >= -1e-9
    assert r["manipulability"] >= scene.robot.min_manipulability - 1e-6
    assert r["pose"] < 1e-9 and r["end"] < 1e-6  # FK is the DH model; the plan ends at F*
    assert arm.check_plan(scene, joint, samples=251)["satisfied"]


def test_uniform_joint_plan_agrees_with_the_adaptive_one():
    """planner.transcription uniform on the Panda scene (the UR5's joint plan is the joint
    straight line, no solve): the same optimum, both re-checked independently."""
    scene, dh, free, joint = planned("panda")
    assert joint.transcription["rounds"] >= 1
    uniform = replace(scene, planner=replace(scene.planner, transcription="uniform"))
    problem = problem_from_scenario(uniform, uniform.initial, uniform.desired)
    other = arm.plan_joint_path(uniform, problem, free)
    assert other.success and other.transcription["mode"] == "uniform"
    assert abs(other.objective - joint.objective) <= 1e-4 * abs(joint.objective)
    r = recheck(uniform, dh, other)
    assert r["limit"] >= -1e-9 and r["speed"] >= -1e-9 and r["end"] < 1e-6


def test_ur5_free_plan_crosses_the_wrist_limit_and_the_joint_plan_unwinds_it():
    """The only free-camera paths turn the short way, past q6's limit; the joint plan turns q6
    the other way round and the camera spins -331 deg about its optical axis."""
    scene = load_scenario(ROOT / "scenarios" / SCENES["ur5"][0])
    free = plan_scenario(scene)
    v = arm.check_plan(scene, free, samples=251)
    first = v["first_violation"]
    assert first["constraint"] == "joint q6 upper"
    assert first["message"].startswith("joint q6 (wrist_3_joint) upper: -")
    # independent: Newton on the DH model along the free plan, from q_initial
    w = np.linspace(0, 1, 251)
    cams = [compose(scene.initial.R, scene.initial.t, free.pose(x).R, free.pose(x).t) for x in w]
    Q = follow_dh(scene, ur5_dh, cams, scene.robot.q_initial)
    upper = limit_arrays("ur5")[1][5] - scene.robot.joint_margin
    assert Q[:, 5].max() > upper + 0.1
    assert abs(first["w_first"] - w[np.argmax(Q[:, 5] > upper)]) <= 1 / 250 + 1e-12
    problem = problem_from_scenario(scene, scene.initial, scene.desired)
    joint = arm.plan_joint_path(scene, problem, free)
    q6 = np.array([joint.joints(x)[5] for x in w])
    assert joint.success and q6[-1] < q6[0] - 5.5 and q6.max() <= upper + 1e-9


def test_a_joint_plan_started_from_the_free_plan_holds_its_bottleneck_rows_from_round_0():
    """§4.2 with a Panda: the joint plan starts from the free-camera plan followed by the arm,
    and its exchange's round 0 holds the rows that start nearly binds at more points than the
    cover (planner._round_zero); the plan passes the independent re-check."""
    from vsplan import planner, transcription

    scene = scenario_from_dict(paper_three_spheres_panda_data())
    free = plan_scenario(scene)
    assert free.success and free.iterations > 0  # a real solve, not the straight line
    problem = problem_from_scenario(scene, scene.initial, scene.desired)
    joint = arm.plan_joint_path(scene, problem, free)
    assert joint.success, joint.message
    assert joint.transcription["round_log"][0]["points"] == (transcription.COVER
                                                             + planner.BOTTLENECK_POINTS)
    r = recheck(scene, panda_dh, joint)
    assert r["limit"] >= -1e-9 and r["speed"] >= -1e-9
    assert r["manipulability"] >= scene.robot.min_manipulability - 1e-6
    assert r["pose"] < 1e-9 and r["end"] < 1e-6


def test_a_joint_plan_past_a_box_starts_its_exchange_from_the_screening_solve():
    """§4.1 (a box, separating planes) with a UR5: the one start, the followed free-camera
    plan, is solved on the screening grid and that solve is the exchange's round 0, as a
    screened route's is; the plan holds every margin by the exact obstacle/pixel oracle on the
    DH model's camera poses, and the URDF limits (plain XML)."""
    from vsplan import planner

    scene = scenario_from_dict(paper_sphere_points_ur5_data())
    problem = problem_from_scenario(scene, scene.initial, scene.desired)
    joint = arm.plan_joint_path(scene, problem, plan_scenario(scene))
    assert joint.success, joint.message
    log = joint.transcription["round_log"]
    assert log[0]["points"] == planner.EXCHANGE_SCREEN_COLLOCATION and len(log) <= 6
    w = np.linspace(0, 1, 1001)
    Q = np.array([p(w) for p in joint_polynomials(joint, scene)]).T
    F0R, F0t = scene.initial.R, scene.initial.t
    poses = [camera_world(scene, ur5_dh, q) for q in Q]
    R = np.array([F0R.T @ Rw for Rw, _ in poses])
    t = np.array([F0R.T @ (tw - F0t) for _, tw in poses])
    worst = dense_shortfall(scene, R, t, w, planner.END_RAMP, len(scene.target.spheres))
    assert set(worst) >= {"fov", "occlusion", "collision", "visibility"}
    assert min(worst.values()) >= -1e-6, worst
    lower, upper, _ = limit_arrays("ur5")
    margin = scene.robot.joint_margin
    assert (Q - (lower + margin)).min() >= -1e-9 and (upper - margin - Q).min() >= -1e-9


def test_solve_writes_the_joint_plan_and_both_verdicts(tmp_path):
    from vsplan.pipeline import solve

    scene = load_scenario(ROOT / "scenarios" / SCENES["ur5"][0])
    res = solve(scene, tmp_path / "out", progress=None, stop_after="plan")
    d = res.to_dict()
    assert d["status"] == "success" and d["robot"]["plan_used"] == "joints"
    assert d["robot"]["first_violation"]["constraint"] == "joint q6 upper"  # the free plan's
    assert d["robot"]["free_plan"]["status"] == "success"
    assert d["robot"]["joint_plan"]["satisfied"]
    jp = d["plan"]["joint_path"]
    assert jp["model"] == "ur5" and jp["degree"] == 4 and jp["q_start"] == list(scene.robot.q_initial)
    assert d["plan"]["degree"] == {"joints": 4}  # not the unused camera polynomials' degrees
    header = (tmp_path / "out" / "plan.csv").read_text().splitlines()[0].split(",")
    assert header[-6:] == [f"q{k}" for k in range(1, 7)]
    rows = np.loadtxt(tmp_path / "out" / "plan.csv", delimiter=",", skiprows=1)
    lower, upper, _ = limit_arrays("ur5")
    assert np.all(rows[:, -6:] >= lower + 0.05 - 1e-9) and np.all(rows[:, -6:] <= upper - 0.05 + 1e-9)
    assert np.abs(rows[0, -6:] - scene.robot.q_initial).max() < 1e-12
    # plan.csv's joints (vectorised plan.joints) are the polynomial evaluated independently
    plan = res.plan
    Q = np.array([p(rows[:, 0]) for p in joint_polynomials(plan, scene)]).T
    assert np.abs(rows[:, -6:] - Q).max() < 1e-9


def test_the_joint_plan_unwinds_the_wrist_the_only_camera_path_crosses():
    """Points near both image borders and a ceiling: the free-camera plan turns the image the
    short way, past q6's limit; the joint plan turns q6 the other way round (-331 deg) under
    the ceiling. The job says why the free plan was not used, by the joint."""
    from vsplan.pipeline import solve

    scene = scenario_from_dict(ur5_short_way_only_data())
    result = solve(scene, None, progress=None, stop_after="plan")
    d = result.to_dict()
    assert d["status"] == "success" and d["robot"]["plan_used"] == "joints", d["reason"]
    assert d["robot"]["free_plan"]["status"] == "success"
    assert d["robot"]["first_violation"]["message"].startswith(
        "joint q6 (wrist_3_joint) upper: -")
    assert d["robot"]["joint_plan"]["satisfied"]
    # independent: Newton on the DH model along the (true-pose) free plan crosses q6's URDF
    # limit; the joint plan's q(w) (numpy polynomials) keeps inside every URDF limit
    free = plan_scenario(scene)
    w = np.linspace(0, 1, 101)
    cams = [compose(scene.initial.R, scene.initial.t, free.pose(x).R, free.pose(x).t) for x in w]
    Q = follow_dh(scene, ur5_dh, cams, scene.robot.q_initial)
    lower, upper, _ = limit_arrays("ur5")
    margin = scene.robot.joint_margin
    assert Q[:, 5].max() > upper[5] - margin + 0.1
    joint = result.plan
    Qj = np.array([p(np.linspace(0, 1, 2001)) for p in joint_polynomials(joint, scene)]).T
    assert joint.success and Qj[-1, 5] < Qj[0, 5] - 5.5
    assert (Qj - (lower + margin)).min() >= -1e-9 and (upper - margin - Qj).min() >= -1e-9


@pytest.mark.parametrize("spent, timed_out", [("all", False), (10, False), (10, True)])
def test_the_end_candidates_share_one_iteration_budget(monkeypatch, spent, timed_out):
    """The shipped Panda scene has 3 distinct end candidates q*: when each plan fails, the
    next one is tried with the iterations left of planner.iteration_budget, and none once it
    is spent (the candidates tried do not depend on the machine's speed). The failure returned
    counts every candidate's iterations, and is a timeout when one candidate reached the
    wall-clock safety net."""
    from dataclasses import dataclass

    from vsplan import planner

    @dataclass(frozen=True)
    class Failed:  # the fields of a Plan that plan_joint_path reads
        budget: dict
        success: bool = False
        status: str = "plan_failed"
        message: str = "no path"

    scene, _, free, _ = planned("panda")
    problem = problem_from_scenario(scene, scene.initial, scene.desired)
    budget, calls = problem.config.iteration_budget, []

    def fake(pr, **options):  # a failed plan that spent `spent` of what it was given
        n = pr.config.iteration_budget if spent == "all" else spent
        calls.append((pr.config.iteration_budget, pr.robot.q_ends[0]))
        return Failed({"iterations": n, "timed_out": timed_out and len(calls) == 2})

    monkeypatch.setattr(planner, "plan_path", fake)
    first = arm.plan_joint_path(scene, problem, free)
    ends = arm.joint_problem(scene, problem, free).robot.q_ends
    assert len(ends) == 3 and first.budget["iterations"] == (budget if spent == "all" else 30)
    assert first.status == ("timeout" if timed_out else "plan_failed")
    assert first.budget["timed_out"] == timed_out
    assert ("planner.max_cpu_time" in first.message) == timed_out
    if spent == "all":
        assert [c[0] for c in calls] == [budget]
    else:
        assert [c[0] for c in calls] == [budget, budget - 10, budget - 20]
        # each of the three candidates once (the first found first, then nearest q° first)
        gaps = np.array([[np.abs(c[1] - q).max() for q in ends] for c in calls])
        assert sorted(gaps.argmin(axis=1)) == [0, 1, 2] and gaps.min(axis=1).max() < 1e-9


def test_a_joint_infeasible_plan_names_the_joint_itself():
    """The UR5 scene at 2 % of its joint speeds: no joint path under the servo's timing keeps
    them. The joint plan's own verdict (phase 1, joint rows relaxed in rad/s) is infeasible and
    names joint speeds; each named shortfall is on its returned q(w) (numpy polynomials), under
    the URDF velocity limits read by plain XML."""
    import re

    from vsplan.spec import load_yaml

    data = load_yaml((ROOT / "scenarios" / SCENES["ur5"][0]).read_text())
    del data["poses"]["initial"]  # derived from q_initial
    data["robot"]["speed_scale"] = 0.02
    # bounded by iterations, not by time: the verdict does not depend on the machine's speed
    data["planner"] = {**data.get("planner", {}), "max_iter": 150, "max_cpu_time": 120.0}
    scene = scenario_from_dict(data)
    problem = problem_from_scenario(scene, scene.initial, scene.desired)
    plan = arm.plan_joint_path(scene, problem, plan_scenario(scene))
    assert plan.status == "infeasible" and "(phase 1) still violates" in plan.message, plan.message
    named = re.findall(r"joint q(\d) speed: (-[\d.e-]+) rad/s at w≈([\d.]+)", plan.message)
    assert named, plan.message
    w = np.linspace(0, 1, 2001)
    polys = joint_polynomials(plan, scene)
    velocity = limit_arrays("ur5")[2]
    for k, value, _ in named:
        i = int(k) - 1
        margin = (scene.robot.speed_scale * velocity[i]
                  - np.abs(polys[i].deriv()(w)) * scene.control.lambda2 * (1 - w))
        assert margin.min() < 0 and abs(margin.min() - float(value)) <= 5e-3 * abs(float(value))


def test_joint_nlp_derivatives_by_row_group_match_finite_differences(record_error):
    """The joint NLP of a selection whose points hold every row, one image row or one joint
    row alone (twice each: those rows' own per-point functions) or a box and an image row (the
    camera rows' group; the joint rows' group at the first point): the assembled constraint
    Jacobian against central differences of the NLP's g, and its Lagrangian Hessian against
    central differences of that Jacobian's J^T lam."""
    import casadi as ca

    from vsplan import planner
    from vsplan.transcription import Selection

    scene = scenario_from_dict(ur5_short_way_only_data())
    problem = arm.joint_problem(scene, problem_from_scenario(scene, scene.initial, scene.desired),
                                ends=1)
    st = planner._structure(problem)
    rows = planner.margin_model(st).rows
    kinds = [r.kind for r in rows]
    fov, joint, box = kinds.index("fov"), kinds.index("joint_speed"), kinds.index("collision")
    sel = Selection((0.2, 0.35, 0.5, 0.65, 0.8, 0.9),
                    (tuple(range(len(rows))), (fov,), (joint,), (fov,), (box, fov), (joint,)))
    built = planner.build(replace(st, collocation=len(sel.w)), sel)
    units = planner._row_units(st, sel, planner.margin_model(st).layout,
                               planner._point_functions(st)[-2], 6)
    assert [u[4].tolist() for u in units] == [[1, 3], [2, 5], [0, 4], [0]]
    p = built.params.pack(planner._param_values(problem, st))
    rng = np.random.default_rng(7)
    x = np.concatenate([0.1 * rng.standard_normal(st.n_path),
                        rng.standard_normal(built.n_x - st.n_path)])
    # IPOPT's NLP is lifted: the pose numbers of every point (joints, rates) near the path's
    x = np.concatenate([x, np.array(built.lift_fn(x[:st.n_path], p)).ravel()
                        + 0.05 * rng.standard_normal(built.n_lift)])
    g = ca.Function("g", [built.nlp["x"], built.nlp["p"]], [built.nlp["g"]])
    jac, hess = built.options["jac_g"], built.options["hess_lag"]
    gx, J = (np.array(v) for v in jac(x, p))
    assert np.abs(gx.ravel() - np.array(g(x, p)).ravel()).max() < 1e-12
    h, eye = 1e-6, np.eye(len(x))
    J_fd = np.column_stack([np.array(g(x + h * e, p) - g(x - h * e, p)).ravel() / (2 * h)
                            for e in eye])
    lam = rng.standard_normal(built.n_g + built.n_lift)
    grad = lambda z: np.array(jac(z, p)[1]).T @ lam  # noqa: E731
    H_fd = np.column_stack([(grad(x + h * e) - grad(x - h * e)) / (2 * h) for e in eye])
    H = np.array(hess(x, p, 0.0, lam))
    iu = np.triu_indices(len(x))
    err_j = np.abs(J - J_fd).max() / max(1.0, np.abs(J_fd).max())
    err_h = np.abs(H[iu] - H_fd[iu]).max() / max(1.0, np.abs(H_fd).max())
    record_error("joint NLP Jacobian by row group vs central FD (rel)", err_j)
    record_error("joint NLP Hessian by row group vs central FD of the Jacobian (rel)", err_h)
    assert err_j < 1e-6 and err_h < 1e-5


def test_joint_length_objective_is_the_exact_integral_of_the_squared_joint_rates():
    """joint_path.length_objective against ∫ |q'(w)|² dw of numpy polynomials (exact), degrees
    1-5 (degree 1: the straight line, |q* - q°|²)."""
    from vsplan.joint_path import JointShape, length_objective

    rng = np.random.default_rng(7)
    for degree in (1, 2, 3, 4, 5):
        shape = JointShape("panda", None, 7, degree)
        x, q0, q1 = rng.normal(size=shape.size), rng.normal(size=7), rng.normal(size=7)
        a = x.reshape(7, max(degree - 1, 0), order="F")
        exact = 0.0
        for k in range(7):
            q = (np.polynomial.Polynomial([q0[k], q1[k] - q0[k]])
                 + np.polynomial.Polynomial([0, 1, -1]) * np.polynomial.Polynomial(
                     a[k] if degree > 1 else [0.0]))
            r = (q.deriv() ** 2).integ()
            exact += r(1.0) - r(0.0)
        got = float(length_objective(shape, x, q0, q1))
        assert abs(got - exact) <= 1e-12 * max(1.0, exact), (degree, got, exact)
