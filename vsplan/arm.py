"""The arm carrying the camera in a scenario: camera pose of joints, reach of F*, path verdict.

The camera pose in the world is ``base · S(FK(q)) · hand_eye`` where S scales the URDF's metres
to the scenario's unit (``RobotSpec.scale``; docs/design.md §17). Scenario validation uses
``initial_camera_pose`` (F° derived from q_initial, or checked against it) and ``check_reach``
(F* reachable by inverse kinematics inside the limits less joint_margin); both raise FieldError
naming the field. ``check_plan`` follows a camera path with resolved-rate inverse kinematics
from q_initial (the continuous joint motion a robot executing it would make) and checks every
sample against the position limits less joint_margin, the velocity limits times speed_scale
(under the servo's timing w = 1 - exp(-lambda2 t)) and the reach; the first violation is named
like ``joint q3 (elbow_joint) upper: -0.02 rad at w≈0.41``. It reports; it changes no plan
(for a joint plan it checks the plan's own q(w)). ``plan_joint_path`` makes
the joint-space plan (vsplan.joint_path in the planner's NLP) from ``joint_problem``, trying
the end joints q* one at a time.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from .geometry import Pose, compose_arrays, invert, rotation_angle
from .robot import Robot, RobotError, ik_seeds, inverse_kinematics, load_robot
from .spec import FieldError

#: camera poses given and derived from q_initial must agree to this (relative length, rad)
CONSISTENCY_TOL = 1e-6


@lru_cache(maxsize=8)
def _kinematics(model: str, tool: str | None) -> Robot:
    return load_robot(model, tool)


def kinematics(spec) -> Robot:
    """The Robot of a RobotSpec (loaded once per model and flange); FieldError on robot.model."""
    try:
        return _kinematics(spec.model, spec.tool)
    except RobotError as exc:
        field = "robot.tool" if "no link" in str(exc) else "robot.model"
        raise FieldError(field, str(exc)) from None


def limits(spec, robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Joint position limits less joint_margin (rad)."""
    return (np.array(robot.lower) + spec.joint_margin, np.array(robot.upper) - spec.joint_margin)


def camera_pose(spec, robot: Robot, q) -> Pose:
    """Camera pose in the world (scenario lengths) at joints q (rad); the one formula is
    joint_path.camera_pose, evaluated here on numbers."""
    from .joint_path import camera_pose as formula, frame_matrix

    R, t = formula(robot, ca.DM(np.asarray(q, float)), ca.DM(frame_matrix(spec.base)),
                   ca.DM(frame_matrix(spec.hand_eye)), spec.scale)
    return Pose(np.array(R, float), np.array(t, float).ravel())


def flange_target(spec, camera: Pose) -> np.ndarray:
    """(4, 4) flange pose in the robot root frame (metres) that puts the camera at ``camera``."""
    return flange_targets(spec, camera.R[None], camera.t[None])[0]


def flange_targets(spec, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(k, 4, 4) flange poses (root frame, metres) of camera poses R (k, 3, 3), t (k, 3) in the
    world: inv(base) · camera · inv(hand_eye), translation divided by the scale."""
    base, eye = invert(spec.base), invert(spec.hand_eye)
    Rf, tf = compose_arrays(*compose_arrays(base.R, base.t, R, t), eye.R, eye.t)
    H = np.zeros((len(t), 4, 4))
    H[:, :3, :3], H[:, :3, 3], H[:, 3, 3] = Rf, tf / spec.scale, 1.0
    return H


def initial_camera_pose(spec, given: Pose | None) -> Pose:
    """F° = base·FK(q_initial)·hand_eye after checking q_initial; ``given`` must agree with it."""
    robot = kinematics(spec)
    q = np.asarray(spec.q_initial, float)
    if len(q) != robot.n:
        raise FieldError("robot.q_initial", f"has {len(q)} values, the {robot.name} has "
                         f"{robot.n} joints ({', '.join(robot.joints)})")
    for i, (lo, hi) in enumerate(zip(robot.lower, robot.upper)):
        if hi - lo <= 2 * spec.joint_margin:
            raise FieldError("robot.joint_margin", f"{spec.joint_margin:g} rad leaves no room "
                             f"in joint q{i + 1} ({robot.joints[i]}): limits [{lo:g}, {hi:g}]")
    lo, hi = limits(spec, robot)
    for i in range(robot.n):
        if not lo[i] <= q[i] <= hi[i]:
            raise FieldError(f"robot.q_initial[{i}]", f"{q[i]:.6g} rad is outside joint "
                             f"q{i + 1} ({robot.joints[i]}) limits [{robot.lower[i]:.6g}, "
                             f"{robot.upper[i]:.6g}] less robot.joint_margin "
                             f"{spec.joint_margin:g}")
    pose = camera_pose(spec, robot, q)
    if given is not None:
        dt = float(np.linalg.norm(given.t - pose.t))
        dr = rotation_angle(given.R.T @ pose.R)
        if dt > CONSISTENCY_TOL * max(1.0, spec.scale) or dr > CONSISTENCY_TOL:
            raise FieldError("poses.initial", f"differs from base·FK(robot.q_initial)·hand_eye "
                             f"by {dt:.4g} (length) and {np.degrees(dr):.4g} deg; omit it (it "
                             f"is derived) or correct it to t = {np.round(pose.t, 6).tolist()}")
    return pose


def reach(spec, robot: Robot, camera: Pose):
    """robot.IKResult of the camera pose (world) inside the limits less joint_margin."""
    lo, hi = limits(spec, robot)
    seeds = ik_seeds(robot, lo, hi, np.asarray(spec.q_initial, float))
    return inverse_kinematics(robot, flange_target(spec, camera), seeds, lo, hi)


def check_reach(spec, desired: Pose) -> tuple:
    """The joints (rad) inside the limits that put the camera at F*; FieldError on
    poses.desired when there are none."""
    robot = kinematics(spec)
    res = reach(spec, robot, desired)
    if not res.converged:
        raise FieldError("poses.desired", f"out of the {robot.name}'s reach inside its joint "
                         f"limits (less robot.joint_margin {spec.joint_margin:g} rad): the "
                         f"closest camera pose is {res.position_error * spec.scale:.4g} (length) "
                         f"and {np.degrees(res.rotation_error):.3g} deg away")
    return tuple(float(v) for v in res.q)


def follow(robot: Robot, targets, q0: np.ndarray, lost_tol: float = 1e-6,
           iterations: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resolved-rate IK along flange poses (k, 4, 4; metres) from q0, no limits: (Q, pos err
    m, rot err rad) per pose; NaN after the first pose missed by more than lost_tol (m, rad)."""
    unbounded = np.full(robot.n, np.inf)
    Q = np.full((len(targets), robot.n), np.nan)
    ep, er = np.full(len(targets), np.nan), np.full(len(targets), np.nan)
    q = np.asarray(q0, float)
    for k, T in enumerate(targets):
        res = inverse_kinematics(robot, T, [q], -unbounded, unbounded, iterations=iterations,
                                 damping=0.01, tol=1e-10)
        q, Q[k], ep[k], er[k] = res.q, res.q, res.position_error, res.rotation_error
        if max(ep[k], er[k]) > lost_tol:
            break
    return Q, ep, er


def manipulability(robot: Robot, q) -> float:
    """Yoshikawa's sqrt(det(J J^T)) of the geometric Jacobian (m-based units)."""
    return float(robot.manipulability(np.asarray(q, float)))


def plan_targets(scenario, plan, w: np.ndarray) -> np.ndarray:
    """Flange poses (k, 4, 4; root frame, metres) that put the camera on a camera Plan (in F°)
    executed from the true F°, at path parameters w: flange_targets of F°·plan(w)."""
    R, t = plan.pose_arrays(w)
    F0 = scenario.initial
    return flange_targets(scenario.robot, *compose_arrays(F0.R, F0.t, R, t))


def _follow_verdict(spec, targets: list, w: np.ndarray, lambda2: float,
                    reach_tol: float = 1e-6) -> dict:
    """Joint-space check of flange poses (4, 4; root frame, metres) at path parameters w
    (docs/design.md §17). Joint speeds assume the servo's timing w(t) = 1 - exp(-lambda2 t),
    dw/dt = lambda2 (1 - w)."""
    robot = kinematics(spec)
    Q, ep, er = follow(robot, targets, np.array(spec.q_initial), reach_tol)
    return _verdict(spec, robot, Q, w, lambda2, reach_tol - np.maximum(ep, er), ep, er)


def _verdict(spec, robot: Robot, Q: np.ndarray, w: np.ndarray, lambda2: float,
             reach_margin: np.ndarray, ep: np.ndarray, er: np.ndarray) -> dict:
    """The checks of _follow_verdict on joints Q (len(w), n) rad; reach_margin (NaN after the
    first pose out of reach), ep, er: position (m) and rotation (rad) residuals per sample."""
    lo, hi = limits(spec, robot)
    lost = np.flatnonzero(reach_margin < 0)
    if lost.size:  # from the first pose the arm cannot reach its joints mean nothing
        Q[lost[0]] = np.nan
    speed = np.abs(np.gradient(Q, w, axis=0)) * (lambda2 * (1.0 - w))[:, None]
    vmax = spec.speed_scale * np.array(robot.velocity)
    checks = []  # (name, joint index or None, margins along w, unit)
    for i in range(robot.n):
        checks.append((f"joint q{i + 1} lower", i, Q[:, i] - lo[i], "rad"))
        checks.append((f"joint q{i + 1} upper", i, hi[i] - Q[:, i], "rad"))
        checks.append((f"joint q{i + 1} speed", i, vmax[i] - speed[:, i], "rad/s"))
    checks.append(("reach", None, reach_margin, "m|rad"))
    margins, first = {}, None
    for name, i, m, unit in checks:
        m = np.where(np.isnan(m) | (m == np.inf), np.inf, m)
        k = int(np.argmin(m))
        margins[name] = {"min_margin": float(m[k]), "unit": unit, "w": float(w[k])}
        bad = np.flatnonzero(m < 0)
        if bad.size and (first is None or w[bad[0]] < first["w_first"]):
            label = (name if i is None
                     else name.replace(f"q{i + 1}", f"q{i + 1} ({robot.joints[i]})"))
            value = (f"{ep[k] * spec.scale:.3g} (length) / {np.degrees(er[k]):.3g} deg off the "
                     "path" if i is None else f"{m[k]:.3g} {unit}")
            first = {"constraint": name, "joint": None if i is None else robot.joints[i],
                     "margin": float(m[k]), "unit": unit, "w": float(w[k]),
                     "w_first": float(w[bad[0]]),
                     "message": f"{label}: {value} at w≈{w[k]:.2f} (violated from "
                                f"w≈{w[bad[0]]:.2f})"}
    sub = Q[:: max(1, len(Q) // 200)]
    sub = sub[np.all(np.isfinite(sub), axis=1)]
    mu = np.array(robot.manipulability.map(len(sub))(sub.T)).ravel() if len(sub) else np.nan
    return {
        "model": robot.name, "joints": list(robot.joints), "samples": int(len(w)),
        "satisfied": first is None, "first_violation": first,
        "violated": sorted(n for n, m in margins.items() if m["min_margin"] < 0),
        "margins": margins, "min_manipulability": float(np.nanmin(mu)),
        "max_speed_ratio": float(np.nanmax(speed / vmax)),
        "reachable_until_w": float(w[lost[0]]) if lost.size else 1.0,
    }


def check_plan(scenario, plan, samples: int = 501) -> dict:
    """The joint-space verdict of a Plan (in F°) executed from the true F°: poses F°·plan(w); for a joint
    plan the same checks on its planned joints q(w) (reach holds by construction)."""
    w = np.linspace(0.0, 1.0, samples)
    if plan.problem.robot is not None:
        spec = scenario.robot
        Q = plan.joints(w)
        zero = np.zeros(samples)
        return _verdict(spec, kinematics(spec), Q, w, scenario.control.lambda2, zero + 1e-6,
                        zero, zero)
    return _follow_verdict(scenario.robot, plan_targets(scenario, plan, w), w,
                           scenario.control.lambda2)


def plan_joint_path(scenario, problem, free=None, **options):
    """The joint plan (planner.plan_path of ``joint_problem``) from the first end candidate q*
    (the free plan's own branch), then, if that fails, from the others one at a time within
    one iteration budget (planner.iteration_budget, so that the candidates tried do not depend
    on the machine's load; planner.max_cpu_time stays the wall-clock safety net); the first
    plan that succeeds, else the first failure with every candidate's iterations, status
    timeout if the wall clock cut a candidate or left one untried (docs/design.md §17)."""
    import time
    from dataclasses import replace

    from .joint_path import MAX_ENDS, SAME_END
    from .planner import plan_path

    t0, first, tried, used, timed_out = time.perf_counter(), None, [], 0, False
    for count in (1, MAX_ENDS):  # the other candidates' IK only when needed
        full = joint_problem(scenario, problem, free, ends=count)
        arm, cfg = full.robot, full.config
        for k, q_end in enumerate(arm.q_ends):
            left = cfg.max_cpu_time - (time.perf_counter() - t0)
            if any(np.max(np.abs(q_end - q)) <= SAME_END for q in tried) \
                    or used >= cfg.iteration_budget:
                continue
            if left <= 0:  # a candidate the wall clock leaves untried: the verdict is the clock's
                timed_out = True
                continue
            tried.append(q_end)
            plan = plan_path(replace(full, robot=arm.only(k), config=replace(
                cfg, max_cpu_time=max(left, 1.0), iteration_budget=cfg.iteration_budget - used)),
                **options)
            used += plan.budget["iterations"]
            timed_out |= plan.budget["timed_out"]
            if plan.success:
                return plan
            first = first or plan
    if first is None:
        return first
    budget = {**first.budget, "iterations": used, "timed_out": timed_out}
    if not timed_out:
        return replace(first, budget=budget)
    # the same rule as plan_path's (docs/design.md §7): a failure after the safety net is a timeout
    message = first.message if "; stopped: " in first.message else (
        f"{first.message}; stopped: the wall-clock limit planner.max_cpu_time = "
        f"{cfg.max_cpu_time:g} s was reached (a timeout)")
    return replace(first, status="timeout", message=message, budget=budget)


def joint_problem(scenario, problem, free=None, samples: int = 41, ends: int | None = None):
    """The planning problem (planner.Problem in the frame of the estimated F°) with the arm's
    joint polynomials (joint_path.ArmProblem); free: a free-camera Plan whose followed joints
    start the solver. The camera moves by FK relative to the true
    F° = base·FK(q_initial)·hand_eye, which the arm knows exactly."""
    from dataclasses import replace

    from .joint_path import MAX_ENDS, arm_problem

    spec = scenario.robot
    robot = kinematics(spec)
    guess = None
    if free is not None and free.success:
        w = np.linspace(0.0, 1.0, samples)
        Q = follow(robot, plan_targets(scenario, free, w), np.asarray(spec.q_initial, float))[0]
        guess = (w, Q)
    return replace(problem, robot=arm_problem(spec, robot, scenario.initial, problem.end,
                                              scenario.control.lambda2, guess,
                                              MAX_ENDS if ends is None else ends))


def verdict_line(v: dict, which: str = "free-camera plan") -> str:
    """One progress line of a check_plan verdict."""
    head = (f"{v['model']}: joint limits, speeds and reach hold along the {which}"
            if v["satisfied"] else f"{v['model']} cannot follow the {which}: "
            f"{v['first_violation']['message']}")
    return f"{head} (min manipulability {v['min_manipulability']:.3g}, {v['samples']} samples)"
