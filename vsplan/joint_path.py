"""Joint-space camera paths (issue #15): joint polynomials q(w), the camera pose by FK, joint rows.

With a robot the planner's path coefficients are those of the joint polynomials

    q(w) = (1 - w) q° + w q* + w (1 - w) sum_k a_k w^k,   k = 0 .. degree - 2,

with q° = q_initial and q* an inverse-kinematics solution at F* (``end_candidates``, tried one
at a time by vsplan.arm.plan_joint_path), and the camera pose in the planning frame F° is
taken from forward kinematics, ``frame · S(FK(q(w))) · hand_eye`` (docs/design.md §17: why
FK, not an equality to a camera polynomial). ``rows`` are the joint rows the planner adds to
the image margins: position limits less joint_margin (rad), speeds under the servo's timing
dw/dt = lambda2 (1 - w) (rad/s) and the manipulability above its floor. ``arm_problem``
gathers the numbers (frames, limits, end candidates, initial guesses from following the
free-camera plan); ``length_objective`` is the joint-space length. One formula for the NLP
and for numbers: every function takes CasADi symbols or numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from . import constraints as cons
from .geometry import Pose, compose, invert
from .robot import Robot, ik_seeds, inverse_kinematics

#: unit of each joint row kind (report margins)
JOINT_UNITS = {"joint": "rad", "joint_speed": "rad/s", "manipulability": "m-based"}
#: at most this many inverse-kinematics solutions at F* are tried as end joints q*
MAX_ENDS = 3
#: stands for an unbounded joint limit (rad, rad/s) in the NLP, which must not see inf
UNBOUNDED = 1e3
#: two IK solutions closer than this (rad, max over joints) are the same end
SAME_END = 1e-3
#: phase 1 (planner.relax_scales): the unit of a joint row's violation, so that a path the arm
#: cannot make is diagnosed by the joint rows it breaks, not by hard rows that make phase 1 fail
RELAX_FLOORS = {"joint": 0.01, "joint_speed": 0.01, "manipulability": 1e-3}


@dataclass(frozen=True)
class JointShape:
    """Joint polynomials of one degree for an arm (model, flange) of n joints; hashable, so it
    can be the planner's path shape. n_rot/n_trans are 0: there are no camera polynomials."""

    model: str
    tool: str | None
    n: int
    degree: int = 4
    n_rot: int = 0
    n_trans: int = 0

    def __post_init__(self):
        if self.degree < 1:
            raise ValueError("robot.joint_degree must be >= 1")

    @property
    def size(self) -> int:
        """Number of scalar decision variables: n (degree - 1) coefficients."""
        return self.n * (self.degree - 1)

    def split(self, x):
        """Coefficient vector (size,) -> a (n, degree - 1), column k = a_k."""
        return ca.reshape(x, self.n, self.degree - 1)


@dataclass(frozen=True, eq=False)
class ArmProblem:
    """The numbers of a joint-space plan: kinematics, frames (scenario lengths), limits less
    the margin (rad), speed limits (rad/s), the servo's lambda2 (1/s), q° and the candidate
    q* (rad, nearest first), a manipulability floor (m-based), and initial guesses per end."""

    shape: JointShape
    robot: Robot
    frame: Pose  # robot root frame in the planning frame F°
    hand_eye: Pose
    scale: float  # scenario length units per metre
    q_start: np.ndarray
    q_ends: tuple  # of (n,) arrays
    lower: np.ndarray
    upper: np.ndarray
    speed: np.ndarray
    lambda2: float
    min_manipulability: float
    guesses: tuple = ()  # per end: tuple of coefficient vectors

    def only(self, route: int) -> "ArmProblem":
        """The same problem with one end q* (and its guesses): one route."""
        return replace(self, q_ends=(self.q_ends[route],),
                       guesses=(self.guesses[route],) if self.guesses else ())

    def to_dict(self, q_end) -> dict:
        """result.json plan.joint_path: model, joints, degree, q° and the q* used (rad)."""
        return {"model": self.robot.name, "joints": list(self.robot.joints),
                "degree": self.shape.degree, "q_start": self.q_start.tolist(),
                "q_end": np.asarray(q_end, float).tolist(),
                "min_manipulability": self.min_manipulability}

    def values(self, route: int) -> dict:
        """The planner's parameter values of route ``route`` (its end q*)."""
        def bounded(v):  # continuous joints, no velocity limit: a large number, not inf
            return np.clip(v, -UNBOUNDED, UNBOUNDED)

        return {"arm_frame": frame_matrix(self.frame), "hand_eye": frame_matrix(self.hand_eye),
                "arm_scale": self.scale, "q_start": self.q_start, "q_end": self.q_ends[route],
                "q_lower": bounded(self.lower), "q_upper": bounded(self.upper),
                "q_speed": bounded(self.speed), "lambda2": self.lambda2,
                "manipulability_floor": self.min_manipulability,
                "guesses": self.guesses[route] if self.guesses else ()}


def robot_of(shape: JointShape) -> Robot:
    """The Robot of a JointShape (loaded once per model and flange)."""
    from .arm import _kinematics

    return _kinematics(shape.model, shape.tool)


def layout(shape: JointShape) -> list:
    """The planner's parameter slices of a joint path (``values``' keys and sizes)."""
    n = shape.n
    return [("arm_frame", (3, 4)), ("hand_eye", (3, 4)), ("arm_scale", (1, 1)),
            ("q_start", (n, 1)), ("q_end", (n, 1)), ("q_lower", (n, 1)), ("q_upper", (n, 1)),
            ("q_speed", (n, 1)), ("lambda2", (1, 1)), ("manipulability_floor", (1, 1))]


def joints_at(shape: JointShape, w, x, q_start, q_end):
    """q(w) (n, 1) in rad; symbols or numbers (docs/design.md §17)."""
    a = shape.split(x if isinstance(x, (ca.SX, ca.MX, ca.DM)) else ca.DM(np.asarray(x, float)))
    poly = ca.DM.zeros(shape.n, 1)
    for k in reversed(range(a.shape[1])):  # Horner
        poly = poly * w + a[:, k]
    return (1 - w) * q_start + w * q_end + w * (1 - w) * poly


def frame_matrix(p: Pose) -> np.ndarray:
    """(3, 4) [R | t] of a pose, as camera_pose takes its frames."""
    return np.hstack([p.R, p.t.reshape(3, 1)])


def camera_pose(robot: Robot, q, frame, hand_eye, scale):
    """(R, t) of the camera in the planning frame at joints q: frame · S(FK(q)) · hand_eye,
    frame and hand_eye as (3, 4) [R | t] in scenario lengths, scale = length units per metre."""
    H = robot.fk(q)
    Rf, tf, Rh, th = frame[:, :3], frame[:, 3], hand_eye[:, :3], hand_eye[:, 3]
    R = ca.mtimes([Rf, H[:3, :3], Rh])
    t = ca.mtimes(Rf, scale * H[:3, 3] + ca.mtimes(H[:3, :3], th)) + tf
    return R, t


@lru_cache(maxsize=16)
def _rates_function(shape: JointShape) -> ca.Function:
    w, x = ca.SX.sym("w"), ca.SX.sym("x", shape.size)
    q0, q1 = ca.SX.sym("q0", shape.n), ca.SX.sym("q1", shape.n)
    q = joints_at(shape, w, x, q0, q1)
    return ca.Function("joint_rates", [w, x, q0, q1], [q, ca.jacobian(q, w)])


def joints_and_rates(shape: JointShape, w, x, q_start, q_end):
    """(q(w), dq/dw(w)), each (n, 1) in rad, affine in the coefficients x; symbols or numbers."""
    return _rates_function(shape)(w, x, q_start, q_end)


def joints_along(shape: JointShape, w: np.ndarray, x, q_start, q_end):
    """(Q, dQ/dw), each (len(w), n) in rad, at path parameters w: one mapped call."""
    w = np.asarray(w, float).reshape(1, -1)
    q, dq = _rates_function(shape).map(w.shape[1])(w, x, q_start, q_end)
    return np.array(q).T, np.array(dq).T


def pose_at(shape: JointShape, w, x, P: dict):
    """(R, t, q, dq/dw) of the joint path at w with parameters P (``layout``)."""
    q, dq_dw = joints_and_rates(shape, w, x, P["q_start"], P["q_end"])
    R, t = camera_pose(robot_of(shape), q, P["arm_frame"], P["hand_eye"], P["arm_scale"])
    return R, t, q, dq_dw


def row_names(shape: JointShape) -> list[tuple[str, str, str]]:
    """(kind, name, unit) of the joint rows, in the order of ``rows``."""
    out = []
    for k in range(shape.n):
        out += [("joint", f"joint q{k + 1} lower", JOINT_UNITS["joint"]),
                ("joint", f"joint q{k + 1} upper", JOINT_UNITS["joint"]),
                ("joint_speed", f"joint q{k + 1} speed", JOINT_UNITS["joint_speed"])]
    return out + [("manipulability", "manipulability", JOINT_UNITS["manipulability"])]


def rows(shape: JointShape, w, q, dq_dw, P: dict) -> list:
    """[(report margin, nlp(requirement))] of the joint rows at w (``row_names``' order).

    Report margins: q - lower, upper - q (rad), speed limit - |dq/dt| (rad/s) with
    dq/dt = dq/dw lambda2 (1 - w), and sqrt(det(J J^T)) - floor. NLP rows are smooth: the speed
    as two one-sided rows, the manipulability squared (each >= 0 iff the report margin >= req).
    """
    robot = robot_of(shape)
    dw_dt = P["lambda2"] * (1 - w)
    dq_dt = dq_dw * dw_dt
    lo, hi = cons.joint_limit_margins(q, P["q_lower"], P["q_upper"])
    speed = cons.joint_speed_margin(dq_dw, dw_dt, P["q_speed"])
    out = []
    for k in range(robot.n):
        v = P["q_speed"][k]
        out.append((lo[k], lambda r, m=lo[k]: m - r))
        out.append((hi[k], lambda r, m=hi[k]: m - r))
        out.append((speed[k], lambda r, k=k, v=v: ca.vertcat(v - r - dq_dt[k], v - r + dq_dt[k])))
    det = cons.manipulability_squared(robot.screws(q))
    floor = P["manipulability_floor"]
    # (a phase-1 requirement below -floor asks for nothing: fmax keeps it from rising again)
    out.append((ca.sqrt(ca.fmax(det, 0)) - floor, lambda r: det - ca.fmax(floor + r, 0) ** 2))
    return out


def length_objective(shape: JointShape, x, q_start, q_end):
    """Integral over [0, 1] of |q'(w)|^2 (rad^2), exact by Gauss-Legendre."""
    nodes, weights = np.polynomial.legendre.leggauss(max(1, shape.degree))
    return sum(float(b) * ca.sumsqr(joints_and_rates(shape, float(a), x, q_start, q_end)[1])
               for a, b in zip(0.5 * (np.asarray(nodes) + 1), 0.5 * np.asarray(weights)))


def fit(shape: JointShape, w: np.ndarray, Q: np.ndarray, q_start, q_end) -> np.ndarray:
    """Least-squares coefficients of a joint path through samples Q (len(w), n) at w; rows with
    NaN (where the arm lost the path) are left out."""
    x = np.zeros(shape.size)
    keep = np.all(np.isfinite(Q), axis=1) & (w > 0) & (w < 1)
    if shape.degree < 2 or keep.sum() < shape.degree:
        return x
    w, Q = w[keep], Q[keep]
    A = np.array([[wk * (1 - wk) * wk**k for k in range(shape.degree - 1)] for wk in w])
    rhs = Q - (1 - w)[:, None] * np.asarray(q_start) - w[:, None] * np.asarray(q_end)
    a = np.linalg.lstsq(A, rhs, rcond=None)[0]  # (degree - 1, n)
    return a.T.reshape(-1, order="F")  # column k = a_k, as in JointShape.split


def wrapped(q, lower, upper) -> np.ndarray:
    """q with each joint outside [lower, upper] moved by a multiple of 2 pi inside it, where one
    fits (the same pose for a revolute joint); the others are left as they are."""
    q = np.array(q, float)
    for k in range(len(q)):
        for turn in (-2 * np.pi, 2 * np.pi, -4 * np.pi, 4 * np.pi):
            if not lower[k] <= q[k] <= upper[k] and lower[k] <= q[k] + turn <= upper[k]:
                q[k] += turn
                break
    return q


def end_candidates(robot: Robot, target: np.ndarray, lower, upper, q_start, floor: float,
                   first=None, count: int = MAX_ENDS, known=None) -> list[np.ndarray]:
    """Distinct IK solutions inside [lower, upper] at a flange pose (m); at most count.

    first: joints near the goal on the arm's current branch (the end of the free-camera plan
    followed), tried first after wrapping by 2 pi into the limits; its solution comes first,
    then the others nearest q_start, those with manipulability >= floor before the rest
    (count 1: the first solution found; else the best count of the first 2 count found).
    known: joints the scenario's reach check found at F* (``RobotSpec.q_desired``), the next
    seed: the first solution of the same seeds at (nearly) the same pose, found again at once."""
    from .arm import manipulability

    seeds = ik_seeds(robot, lower, upper, wrapped(q_start, lower, upper))
    if known is not None:
        seeds.insert(0, np.asarray(known, float))
    if first is not None:
        seeds.insert(0, wrapped(first, lower, upper))
    found = []
    for s in seeds:
        res = inverse_kinematics(robot, target, [s], lower, upper)
        if res.converged and all(np.max(np.abs(res.q - f)) > SAME_END for f in found):
            found.append(res.q)
        if len(found) == (1 if count == 1 else 2 * count):  # each IK costs ~20-100 ms
            break
    head = found[:1] if first is not None else []

    def key(q):
        return (manipulability(robot, q) < floor, float(np.linalg.norm(q - q_start)))

    return (head + sorted(found[len(head):], key=key))[:count]


def arm_problem(spec, robot: Robot, initial: Pose, end: Pose, lambda2: float,
                follow: tuple | None = None, ends: int = MAX_ENDS) -> ArmProblem:
    """The ArmProblem of a RobotSpec in the planning frame ``initial`` (the camera pose at
    q_initial, world), towards ``end`` (F* in that frame) with at most ``ends`` end
    candidates. follow: (w, Q) joints of an arm following the free-camera plan
    (``arm.follow``; NaN where lost), an initial guess."""
    from .arm import flange_target, limits

    lo, hi = limits(spec, robot)
    q0 = np.asarray(spec.q_initial, float)
    goal = flange_target(spec, compose(initial, end))
    last = None
    if follow is not None and np.all(np.isfinite(follow[1][-1])):
        last = follow[1][-1]
    ends = end_candidates(robot, goal, lo, hi, q0, spec.min_manipulability, last, ends,
                          spec.q_desired)
    if not ends:
        raise ValueError("poses.desired: no joints inside the limits reach F* (robot)")
    shape = JointShape(spec.model, spec.tool, robot.n, spec.joint_degree)
    # The followed free plan ends on the first end's branch: a guess for that end alone.
    guesses = ((fit(shape, follow[0], follow[1], q0, ends[0]),),) + ((),) * (len(ends) - 1) \
        if last is not None else ()
    return ArmProblem(
        shape=shape, robot=robot, frame=compose(invert(initial), spec.base),
        hand_eye=spec.hand_eye, scale=spec.scale, q_start=q0, q_ends=tuple(ends), lower=lo,
        upper=hi, speed=spec.speed_scale * np.array(robot.velocity), lambda2=float(lambda2),
        min_manipulability=float(spec.min_manipulability), guesses=guesses)
