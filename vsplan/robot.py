"""A serial robot arm from its URDF: joint limits, forward kinematics and the geometric Jacobian.

``load_robot('ur5' | 'panda' | path)`` reads a URDF (the UR5 and the Panda ship as
kinematic-only package data, vsplan/robots/) with adam-robotics (extra ``robot``) and returns a
``Robot``: the actuated joints from the root link to the flange (``tool``) in chain order, their
position limits (rad) and velocity limits (rad/s), ``fk``: q -> (4, 4) flange pose in the robot's
root frame (metres), and ``jacobian``: q -> (6, n) geometric Jacobian [v; omega] of the flange
origin, both in the root frame, as casadi.Functions (callable on numbers and on symbols);
``screws``: the joints' unit twists in the middle joint's frame, a cheaper Jacobian with the
same det(J J^T) (``manipulability``). ``inverse_kinematics`` is damped least squares kept
inside the limits (docs/design.md §17).
Poses follow docs/design.md §3; lengths here are the URDF's metres, scaling to a scenario's
unit is the caller's (``scaled_pose``).
"""

from __future__ import annotations

import importlib.resources
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .constraints import manipulability_squared
from .geometry import rotvec_from_matrix

#: name -> (URDF file in vsplan/robots, flange link)
BUILTIN = {"ur5": ("ur5.urdf", "tool0"), "panda": ("panda.urdf", "panda_link8")}


class RobotError(ValueError):
    """A URDF that cannot be used (unreadable, no chain to the flange, missing library)."""


@dataclass(frozen=True)
class Robot:
    """A serial arm: joint names and limits (rad, rad/s), fk and jacobian in the root frame (m)."""

    name: str
    root: str
    tool: str
    joints: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    velocity: tuple[float, ...]
    fk: ca.Function
    jacobian: ca.Function
    #: links from the root to the flange (the root, then each chain joint's child link) and
    #: ``origins``: q -> (3, len(links)) their origins in the root frame (m), for drawing the arm
    links: tuple[str, ...] = ()
    origins: ca.Function | None = None
    #: q -> (6, n) unit twists [v; omega] of the joints in the frame of the middle actuated
    #: joint (``joint_screws``): det(S S^T) = det(J J^T) of ``jacobian`` at a fraction of the cost
    screws: ca.Function | None = None
    #: q -> (H, J): fk and jacobian in one call (inverse kinematics)
    fk_jacobian: ca.Function | None = None
    #: q -> Yoshikawa's sqrt(det(J J^T)) (m-based), from ``screws``
    manipulability: ca.Function | None = None

    @property
    def n(self) -> int:
        """Number of actuated joints."""
        return len(self.joints)


def urdf_path(model: str) -> Path:
    """The URDF file of a built-in model name, or ``model`` itself as a path."""
    if model in BUILTIN:
        return Path(str(importlib.resources.files("vsplan") / "robots" / BUILTIN[model][0]))
    return Path(model)


def _chain(root_el: ET.Element, tool: str | None) -> tuple[str, str, list[ET.Element]]:
    """(root link, flange link, joint elements from root to flange) of a URDF tree."""
    joints = root_el.findall("joint")
    parent_of = {j.find("child").get("link"): j for j in joints}
    links = [l.get("name") for l in root_el.findall("link")]
    roots = [l for l in links if l not in parent_of]
    if len(roots) != 1:
        raise RobotError(f"the URDF must have one root link, it has {len(roots)}")

    def path_to(link: str) -> list[ET.Element]:
        out = []
        while link in parent_of:
            out.append(parent_of[link])
            link = parent_of[link].find("parent").get("link")
        return out[::-1]

    if tool is None:  # the leaf behind the most actuated joints
        leaves = [l for l in links if l not in {j.find("parent").get("link") for j in joints}]
        depth = {l: sum(j.get("type") != "fixed" for j in path_to(l)) for l in leaves}
        best = max(depth.values(), default=0)
        deepest = [l for l in leaves if depth[l] == best]
        if len(deepest) != 1:
            raise RobotError(f"name the flange link: the leaves {deepest} are equally deep")
        tool = deepest[0]
    if tool not in links:
        raise RobotError(f"the URDF has no link {tool!r}")
    return roots[0], tool, path_to(tool)


def load_robot(model: str, tool: str | None = None) -> Robot:
    """The arm of a built-in model ('ur5', 'panda') or of a URDF path; fk/jacobian via adam."""
    try:
        import adam.casadi as adam_casadi
    except ImportError:
        raise RobotError("robot kinematics need adam-robotics: "
                         "pip install 'vsplan[robot]'") from None
    path = urdf_path(model)
    if model in BUILTIN and tool is None:
        tool = BUILTIN[model][1]
    try:
        tree = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise RobotError(f"cannot read the URDF {path}: {exc}") from None
    try:  # a hand-written URDF may lack elements or numbers: one line, not a traceback
        return _robot(adam_casadi, model, path, tree, tool)
    except RobotError:
        raise
    except Exception as exc:  # noqa: BLE001 - ElementTree, float() or adam's parser
        raise RobotError(f"the URDF {path} is not usable: {type(exc).__name__}: {exc}") from None


def _robot(adam_casadi, model: str, path: Path, tree: ET.Element, tool: str | None) -> Robot:
    """load_robot's work on a parsed URDF tree."""
    root, tool, chain = _chain(tree, tool)
    moving = [j for j in chain if j.get("type") != "fixed"]
    for j in moving:
        if j.get("type") not in ("revolute", "continuous"):
            raise RobotError(f"joint {j.get('name')!r}: only revolute/continuous joints are "
                             "supported")
    if not moving:
        raise RobotError(f"no actuated joint between {root!r} and {tool!r}")
    names = tuple(j.get("name") for j in moving)
    lower, upper, velocity = [], [], []
    for j in moving:
        lim = j.find("limit")
        bounded = j.get("type") == "revolute" and lim is not None
        lower.append(float(lim.get("lower", "-inf")) if bounded else -np.inf)
        upper.append(float(lim.get("upper", "inf")) if bounded else np.inf)
        velocity.append(float(lim.get("velocity", "inf")) if lim is not None else np.inf)
        if not (lower[-1] <= upper[-1] and velocity[-1] > 0):
            raise RobotError(f"joint {j.get('name')!r}: needs lower <= upper and velocity > 0, "
                             f"got [{lower[-1]:g}, {upper[-1]:g}], velocity {velocity[-1]:g}")
    kd = adam_casadi.KinDynComputations(str(path), list(names))
    q = ca.SX.sym("q", len(names))
    H = kd.forward_kinematics(tool, ca.SX.eye(4), q)
    J = kd.jacobian(tool, ca.SX.eye(4), q)[:, 6:]  # fixed base: drop the 6 floating-base columns
    links = (root, *(j.find("child").get("link") for j in chain))
    P = ca.horzcat(*(kd.forward_kinematics(link, ca.SX.eye(4), q)[:3, 3] for link in links))
    try:
        S = joint_screws(kd, root, tool, q)
    except Exception:  # noqa: BLE001 - adam's joint models changed: the Jacobian, same det
        S = J
    return Robot(
        name=model if model in BUILTIN else tree.get("name", path.stem), root=root, tool=tool,
        joints=names, lower=tuple(lower), upper=tuple(upper), velocity=tuple(velocity),
        fk=ca.Function("fk", [q], [H], ["q"], ["H"]),
        jacobian=ca.Function("jacobian", [q], [J], ["q"], ["J"]),
        links=links, origins=ca.Function("origins", [q], [P], ["q"], ["P"]),
        screws=ca.Function("screws", [q], [S], ["q"], ["S"]),
        fk_jacobian=ca.Function("fk_jacobian", [q], [H, J], ["q"], ["H", "J"]),
        manipulability=ca.Function("manipulability", [q],
                                   [ca.sqrt(ca.fmax(manipulability_squared(S), 0))], ["q"], ["m"]),
    )


def joint_screws(kd, root: str, tool: str, q: ca.SX) -> ca.SX:
    """(6, n) unit twists [v; omega] of the actuated joints in the frame of the middle one,
    composed from adam's joint models as its forward_kinematics composes them.

    Column i is Ad(H_k^-1 H_i) s_i (H_i: joint i's frame in the root, s_i its motion subspace,
    k the middle joint), i.e. the flange Jacobian moved to frame k and to a reference point at
    its origin: S = Ad(H_k^-1) [I, [p_flange]x; 0, I] J, and both matrices have determinant 1,
    so det(S S^T) = det(J J^T) (Yoshikawa's manipulability squared). Frame k removes the
    motion of joints 1..k from the columns after k and of k..n from those before; measured on
    the Panda: 497 instructions, AD Hessian 8.0k, against 1.6k / 48k through ``jacobian``.
    """
    alg = kd.rbdalgos
    m = alg.math
    qa = m.asarray(q)
    steps, subspaces, index = [], [], []  # per actuated joint: transform from the previous one
    H = m.factory.eye(4)
    for joint in alg.model.get_joints_chain(root, tool):
        if joint.idx is None:  # a fixed joint: part of the next actuated joint's step
            H = H @ joint.homogeneous(q=m.zeros_like(qa[..., 0]))
            continue
        steps.append(H @ joint.homogeneous(q=qa[..., joint.idx]))
        subspaces.append(joint.motion_subspace())
        index.append(joint.idx)
        H = m.factory.eye(4)
    n = len(steps)
    k = (n - 1) // 2
    cols = [None] * n
    cols[k] = subspaces[k]
    H = m.factory.eye(4)
    for i in range(k + 1, n):  # frame i in frame k: steps k+1 .. i
        H = H @ steps[i]
        cols[i] = m.adjoint(H) @ subspaces[i]
    H = m.factory.eye(4)
    for i in range(k - 1, -1, -1):  # frame i in frame k: (steps i+1 .. k)^-1
        H = H @ m.homogeneous_inverse(steps[i + 1])
        cols[i] = m.adjoint(H) @ subspaces[i]
    out = [None] * n
    for i, c in zip(index, cols):
        out[i] = c.array if hasattr(c, "array") else c
    return ca.horzcat(*out)


def scaled_pose(H, scale: float):
    """A (4, 4) pose with its translation multiplied by ``scale`` (metres -> scenario unit)."""
    return ca.vertcat(ca.horzcat(H[:3, :3], scale * H[:3, 3]), H[3, :]) if isinstance(
        H, (ca.SX, ca.MX)) else np.vstack([np.hstack([H[:3, :3], scale * H[:3, 3:4]]), H[3:]])


@dataclass(frozen=True)
class IKResult:
    """Closest pose found: joints q (rad), position error (m) and rotation error (rad) left."""

    q: np.ndarray
    position_error: float
    rotation_error: float
    converged: bool


def numeric(f: ca.Function):
    """q -> the outputs of a casadi.Function of one input, as dense C-ordered numpy arrays (as
    ``np.array`` of its DM outputs, so that products with them round alike), evaluated through
    CasADi's FunctionBuffer without DM conversions (docs/design.md §17)."""
    if not all(f.sparsity_out(i).is_dense() for i in range(f.n_out())):
        mx = f.mx_in()  # the buffer writes dense arrays: densify structural zeros once
        f = ca.Function(f.name(), mx, [ca.densify(o) for o in f.call(mx)])
    buf, run = f.buffer()
    arg, outs = np.zeros(f.nnz_in(0)), [np.zeros(f.numel_out(i)) for i in range(f.n_out())]
    buf.set_arg(0, memoryview(arg))
    for i, o in enumerate(outs):
        buf.set_res(i, memoryview(o))
    views = [o.reshape(f.size_out(i), order="F") for i, o in enumerate(outs)]

    def call(q, buf=buf):  # buf: the buffer run() writes through must outlive it
        q = np.asarray(q, float).ravel()
        if q.size != arg.size:  # arg[:] = q would broadcast a single number silently
            raise ValueError(f"{f.name()}: {q.size} joint values, expected {arg.size}")
        arg[:] = q
        run()
        return [np.array(v, order="C") for v in views]  # copies: the buffer is reused

    return call


def _pose_error(H: np.ndarray, target: np.ndarray) -> np.ndarray:
    """6-vector [target - p; rotvec(R_target R^T)], root frame (m, rad)."""
    rot = rotvec_from_matrix(target[:3, :3] @ H[:3, :3].T, check=False)  # FK: a rotation
    return np.concatenate([target[:3, 3] - H[:3, 3], rot])


def inverse_kinematics(robot: Robot, target: np.ndarray, seeds: list[np.ndarray],
                       lower: np.ndarray, upper: np.ndarray, iterations: int = 200,
                       damping: float = 0.05, tol: float = 1e-9) -> IKResult:
    """Damped least squares from each seed, kept inside [lower, upper]; best result kept.

    target is the flange pose in the root frame (m); stops at ``tol`` (m and rad) per seed, and
    abandons a seed whose error stalls (``STALL_WINDOW``). A joint at a limit that the step
    would push further out is held there and the step re-solved without it (``_step``).
    """
    best = None
    fk_jacobian = numeric(robot.fk_jacobian)
    for seed in seeds:
        q = np.clip(np.asarray(seed, float), lower, upper)
        errors = []
        for _ in range(iterations):
            H, J = fk_jacobian(q)
            e = _pose_error(H, target)
            err = float(np.linalg.norm(e))
            if err < tol or (len(errors) >= STALL_WINDOW
                             and err > STALL_RATIO * errors[-STALL_WINDOW]):
                break
            errors.append(err)
            lam2 = damping**2 * min(1.0, err)  # less damping close to the goal
            q = np.clip(q + _step(J, e, lam2, q, lower, upper), lower, upper)
        e = _pose_error(fk_jacobian(q)[0], target)
        cand = IKResult(q, float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:])),
                        bool(np.linalg.norm(e) < 1e-6))
        if best is None or (cand.position_error + cand.rotation_error
                            < best.position_error + best.rotation_error):
            best = cand
        if best.converged:
            break
    return best


#: a seed whose pose error is above STALL_RATIO times its error STALL_WINDOW iterations
#: earlier is abandoned (measured on the Panda: seeds that fail sit at 0.6-1.0 from iteration
#: ~30 on, those that converge drop by 10x every ~10-20 iterations)
STALL_WINDOW, STALL_RATIO = 25, 0.9


def _step(J: np.ndarray, e: np.ndarray, lam2: float, q: np.ndarray, lower: np.ndarray,
          upper: np.ndarray) -> np.ndarray:
    """Damped least-squares joint step (rad) towards pose error e; joints at a limit that the
    step pushes outwards are held and the step re-solved in the others (clipping them instead
    slows the convergence to linear: 170 iterations on a Panda pose, 20 held)."""
    free = np.ones(len(q), bool)
    while True:
        Jf = J * free
        dq = Jf.T @ np.linalg.solve(Jf @ Jf.T + lam2 * np.eye(len(e)), e)
        out = free & (((q <= lower) & (dq < 0)) | ((q >= upper) & (dq > 0)))
        if not out.any():
            return dq
        free &= ~out


def ik_seeds(robot: Robot, lower: np.ndarray, upper: np.ndarray, first: np.ndarray | None,
             count: int = 12, seed: int = 0) -> list[np.ndarray]:
    """``first`` (if given) then ``count`` deterministic uniform draws inside finite limits."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(lower), lower, -np.pi)
    hi = np.where(np.isfinite(upper), upper, np.pi)
    out = [] if first is None else [np.asarray(first, float)]
    return out + [rng.uniform(lo, hi) for _ in range(count)]
