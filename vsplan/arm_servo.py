"""Execution through the arm: the servo's camera twist becomes joint velocities (eye-in-hand).

``camera_kinematics`` is one casadi.Function q -> (camera pose in the world, camera-frame
Jacobian): the pose is the planner's (``joint_path.camera_pose``), the Jacobian the robot's
geometric Jacobian (vsplan.robot, adam / CasADi AD) moved to the camera and its frame.
``ArmDrive`` is the joint-velocity controller the servo loop runs when the scenario has a robot:
damped least squares of the camera twist with damping that grows as the smallest singular
value falls below ``SINGULAR_EPS`` (Chiaverini's variable damping), a redundant arm kept on a
joint plan's joints in the null space, joint speeds scaled down together to the velocity
limits times speed_scale, joints integrated exactly (zero-order hold: q is piecewise linear),
camera pose = FK(q)·hand_eye.
A command that would take a joint past its position limit less joint_margin is refused: a
protective stop, the run ends failed with the joint and the time named (``JointRun.stop``).
Jacobian rows are [v / scale; omega]: metres and radians whatever the scenario's length unit.
Design and measurements: docs/design.md §17.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import arm
from .robot import numeric

#: the damping starts where the smallest singular value of the camera Jacobian falls below this
#: (m/rad or rad/rad; docs/design.md §17)
SINGULAR_EPS = 0.02
#: damping factor lambda reached at a singularity (same units)
DAMPING_MAX = 0.02


def camera_kinematics(spec, robot) -> ca.Function:
    """q (rad) -> (R camera->world, t camera centre in the world (scenario length), J (6, n):
    camera-frame twist [v / scale (m/s); omega (rad/s)] per joint rate) of a RobotSpec."""
    from .joint_path import camera_pose, frame_matrix

    q = ca.SX.sym("q", robot.n)
    H, Jf = robot.fk(q), robot.jacobian(q)
    R, t = camera_pose(robot, q, *(ca.DM(frame_matrix(p)) for p in (spec.base, spec.hand_eye)),
                       spec.scale)
    r = H[:3, :3] @ ca.DM(spec.hand_eye.t / spec.scale)  # flange -> camera centre, root (m)
    Rc = H[:3, :3] @ ca.DM(spec.hand_eye.R)  # camera -> root
    rx = ca.vertcat(ca.horzcat(0, -r[2], r[1]), ca.horzcat(r[2], 0, -r[0]),
                    ca.horzcat(-r[1], r[0], 0))
    v = Jf[:3, :] - rx @ Jf[3:, :]  # v_camera = v_flange + omega x r
    J = ca.vertcat(Rc.T @ v, Rc.T @ Jf[3:, :])
    return ca.Function("camera_kinematics", [q], [R, t, J], ["q"], ["R", "t", "J"])


def dls_rates(svd: tuple, twist: np.ndarray, eps: float = SINGULAR_EPS,
              lam_max: float = DAMPING_MAX) -> np.ndarray:
    """Joint rates (n,) of J dq ≈ twist by damped least squares, from svd = (U, S, Vt) of J
    (np.linalg.svd, full_matrices=False): lambda^2 = lam_max^2 (1 - (sigma_min / eps)^2)
    below eps, else 0 (no damping)."""
    U, S, Vt = svd
    smin = float(S[-1])
    lam2 = lam_max**2 * (1.0 - (smin / eps) ** 2) if smin < eps else 0.0
    return Vt.T @ (S / (S * S + lam2) * (U.T @ twist))


def joint_label(robot, i: int) -> str:
    """'q3 (elbow_joint)'."""
    return f"q{i + 1} ({robot.joints[i]})"


@dataclass(frozen=True)
class JointRun:
    """The joints of an executed run, one row per recorded step of the Execution.

    q[k] (rad) at t[k]; dq[k] (rad/s) the rate applied from t[k] to t[k+1] (zero on a row
    without command); sigma[k] the smallest singular value of the camera Jacobian at q[k];
    ratio[k] the largest requested |dq_i| / vmax_i before the speed scaling. lower / upper:
    the limits less joint_margin, vmax the velocity limits times speed_scale. stop: the
    protective stop (joint, side, time, message) or None.
    """

    model: str
    joints: tuple[str, ...]
    q: np.ndarray = field(repr=False)
    dq: np.ndarray = field(repr=False)
    sigma: np.ndarray = field(repr=False)
    ratio: np.ndarray = field(repr=False)
    lower: np.ndarray = field(repr=False)
    upper: np.ndarray = field(repr=False)
    vmax: np.ndarray = field(repr=False)
    stop: dict | None = None

    def outcome(self) -> str:
        """joint_limit (stopped) | near_singularity (damping was on) | speed_limited | ok."""
        if self.stop is not None:
            return "joint_limit"
        if np.any(self.sigma < SINGULAR_EPS):
            return "near_singularity"
        return "speed_limited" if np.any(self.ratio > 1.0) else "ok"

    def position_margins(self) -> np.ndarray:
        """(steps, n) distance of each joint to its nearer limit less joint_margin (rad)."""
        return np.minimum(self.q - self.lower, self.upper - self.q)

    def min_margins(self) -> dict:
        """{'joint': min over steps and joints of the distance to the limits less joint_margin
        (rad), 'joint_speed': of vmax - |dq| (rad/s)}: the plan's joint kinds, executed."""
        pos = self.position_margins()
        return {"joint": float(pos.min()) if pos.size else None,
                "joint_speed": float((self.vmax - np.abs(self.dq)).min()) if self.dq.size
                else None}

    def to_dict(self, t: np.ndarray) -> dict:
        """The 'arm' part of a run in result.json (docs/design.md §5); t: the run's times (s)."""
        t = np.asarray(t, float)
        k = int(np.argmin(self.sigma)) if self.sigma.size else 0
        sat = np.flatnonzero(self.ratio > 1.0)
        damped = np.flatnonzero(self.sigma < SINGULAR_EPS)
        margin = self.position_margins()
        i_m = np.unravel_index(int(np.argmin(margin)), margin.shape) if margin.size else (0, 0)
        return {
            "model": self.model, "joints": list(self.joints), "outcome": self.outcome(),
            "stop": self.stop,
            "min_position_margin": {"value": float(margin[i_m]) if margin.size else None,
                                    "joint": self.joints[i_m[1]], "time_s": float(t[i_m[0]])},
            "max_speed_ratio": float(np.max(np.abs(self.dq) / self.vmax)) if self.dq.size
            else 0.0,
            "speed_limited": None if not sat.size else {
                "steps": int(sat.size), "first_time_s": float(t[sat[0]]),
                "max_requested_ratio": float(self.ratio.max())},
            "min_singular_value": float(self.sigma[k]) if self.sigma.size else None,
            "min_singular_value_time_s": float(t[k]) if self.sigma.size else None,
            "damped": None if not damped.size else {
                "steps": int(damped.size), "first_time_s": float(t[damped[0]])},
            "singular_eps": SINGULAR_EPS, "damping_max": DAMPING_MAX,
        }


class ArmDrive:
    """The arm under joint-velocity control: state q, camera pose by FK, DLS of the twist."""

    def __init__(self, scenario):
        spec = scenario.robot
        self.robot = arm.kinematics(spec)
        self.fn = numeric(camera_kinematics(spec, self.robot))  # one call per servo step
        self.lower, self.upper = arm.limits(spec, self.robot)
        self.vmax = spec.speed_scale * np.array(self.robot.velocity, float)
        self.scale, self.margin = float(spec.scale), float(spec.joint_margin)
        self.q = np.array(spec.q_initial, float)
        self._eval()

    def _eval(self) -> None:
        self.R, t, self.J = self.fn(self.q)
        self.t = t.reshape(3)
        self.svd = np.linalg.svd(self.J, full_matrices=False)
        self.sigma = float(self.svd[1][-1])

    def rates(self, twist: np.ndarray, dt: float, time_s: float, joint_ref=None,
              gain: float = 0.0) -> tuple[np.ndarray, float, dict | None]:
        """(joint rates (n,) rad/s within vmax, requested max |dq|/vmax, protective stop or
        None) of a camera-frame twist (scenario length/s, rad/s) held for dt (s).

        joint_ref: (q_ref, dq_ref/dt) planned joints; a redundant arm tracks them in the null
        space of J (rates dq_ref + gain (q_ref - q), 1/s), which leaves the camera twist as is.
        """
        v = np.concatenate([np.asarray(twist[:3], float) / self.scale, twist[3:]])
        dq = dls_rates(self.svd, v)
        Vt = self.svd[2]
        if joint_ref is not None and self.robot.n > Vt.shape[0]:
            z = np.asarray(joint_ref[1], float) + gain * (np.asarray(joint_ref[0]) - self.q)
            dq = dq + z - Vt.T @ (Vt @ z)
        ratio = float(np.max(np.abs(dq) / self.vmax))
        if ratio > 1.0:  # the drives' speed limit: slow down, keep the direction
            dq = dq / ratio
        q1 = self.q + dq * dt
        out = np.flatnonzero((q1 < self.lower) | (q1 > self.upper))
        if not out.size:
            return dq, ratio, None
        # the joint that would reach its limit first within the step
        bound = np.where(dq > 0, self.upper, self.lower)
        frac = np.where(dq != 0, (bound - self.q) / np.where(dq != 0, dq * dt, 1.0), np.inf)
        i = int(out[np.argmin(frac[out])])
        side = "upper" if dq[i] > 0 else "lower"
        lim = self.upper[i] if dq[i] > 0 else self.lower[i]
        urdf = (self.robot.upper if dq[i] > 0 else self.robot.lower)[i]
        stop = {"constraint": f"joint q{i + 1} {side}", "joint": self.robot.joints[i],
                "index": i, "side": side, "time_s": float(time_s), "q": float(self.q[i]),
                "dq": float(dq[i]), "limit": float(lim),
                "message": f"joint {joint_label(self.robot, i)} {side} limit {lim:.4g} rad "
                           f"(URDF {urdf:.4g} less joint_margin {self.margin:g}) would be "
                           f"crossed at t = {time_s:.2f} s (q = {self.q[i]:.4g} rad, "
                           f"{dq[i]:+.3g} rad/s): protective stop"}
        return np.zeros_like(dq), ratio, stop

    def advance(self, dq: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Move the joints at rates dq for dt; the new camera pose (R, t) in the world."""
        self.q = self.q + np.asarray(dq, float) * dt
        self._eval()
        return self.R, self.t

    def run(self, q, dq, sigma, ratio, stop) -> JointRun:
        """The JointRun of recorded rows."""
        return JointRun(self.robot.name, self.robot.joints, np.asarray(q, float),
                        np.asarray(dq, float), np.asarray(sigma, float), np.asarray(ratio, float),
                        self.lower, self.upper, self.vmax, stop)


@dataclass(frozen=True)
class PlanJoints:
    """The joints an arm following a free-camera plan makes: q (k, n) rad at path parameters
    w (k,), resolved-rate IK of the camera path from q_initial (``arm.follow``; NaN from the
    first pose the arm cannot reach). A joint plan's own joints are ``plan.joints``."""

    joints: tuple[str, ...]
    w: np.ndarray = field(repr=False)
    q: np.ndarray = field(repr=False)


def plan_joints(scenario, plan, rows: int = 201, reach_tol: float = 1e-6) -> PlanJoints:
    """PlanJoints of a free-camera Plan (in F°) executed from the true F°, at `rows` evenly
    spaced w."""
    spec = scenario.robot
    robot = arm.kinematics(spec)
    w = np.linspace(0.0, 1.0, int(rows))
    Q, ep, er = arm.follow(robot, arm.plan_targets(scenario, plan, w),
                           np.array(spec.q_initial, float), reach_tol)
    Q[~(np.maximum(ep, er) <= reach_tol)] = np.nan  # the missed pose and all after it
    return PlanJoints(robot.joints, w, Q)
