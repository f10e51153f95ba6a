"""Rotations and rigid motions: skew, SO(3) exp/log, Cayley vectors, poses, SE(3) twists.

Conventions (docs/design.md §3): a pose (R, t) maps camera coordinates to the parent frame,
R's columns are the camera axes and t is the camera centre in the parent frame. A twist
(v, w) is the camera velocity expressed in the camera frame, translation first.

``skew`` and ``matrix_from_cayley`` accept CasADi symbols as well as numbers, because the
planner builds the camera pose symbolically from the Cayley path (docs/math.md §6); everything
else is numeric (numpy). Many poses at once (a sampled plan, a recorded run) are arrays R
(k, 3, 3), t (k, 3): ``compose_arrays``, ``camera_from_parent_arrays`` and
``parent_from_camera_arrays`` are the stacked forms, ``PoseView`` reads one row as a pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

_SYMBOLIC = (ca.SX, ca.MX)


def _is_symbolic(x) -> bool:
    return isinstance(x, _SYMBOLIC)


def skew(v):
    """[v]x, the (3, 3) matrix with [v]x u = v x u; numpy array or CasADi symbol, shape (3,)."""
    if _is_symbolic(v):
        return ca.vertcat(
            ca.horzcat(0, -v[2], v[1]),
            ca.horzcat(v[2], 0, -v[0]),
            ca.horzcat(-v[1], v[0], 0),
        )
    v = np.asarray(v, dtype=float).reshape(3)
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def vee(S: np.ndarray) -> np.ndarray:
    """The vector v of a skew matrix [v]x (the antisymmetric part of S is used)."""
    S = np.asarray(S, dtype=float)
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def vector3(v, name: str) -> np.ndarray:
    """v as a (3,) float array of finite numbers, or ValueError naming the field."""
    a = np.asarray(v, dtype=float)
    if a.size != 3 or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {np.asarray(v).tolist()!r}")
    return a.reshape(3)


def check_rotation(R, tol: float = 1e-6) -> np.ndarray:
    """Return R as a (3, 3) float array or raise ValueError if it is not in SO(3)."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"expected a (3, 3) rotation matrix, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ValueError("rotation matrix has non-finite entries")
    ortho, det = _rotation_defects(R)
    if ortho > tol or abs(det - 1.0) > tol:
        raise ValueError(
            f"expected a rotation matrix, |R^T R - I| = {ortho:.2g}, det = {det:.6g}"
        )
    return R


def _rotation_defects(R: np.ndarray):
    """(max |R^T R - I|, det R) of a (..., 3, 3) stack of matrices, per matrix."""
    return np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1)), np.linalg.det(R)


def first_non_rotation(R, tol: float = 1e-6) -> int | None:
    """Index of the first matrix of R (n, 3, 3) that check_rotation refuses, or None (one
    vectorised pass instead of n checks)."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    with np.errstate(invalid="ignore"):  # a non-finite matrix is refused below
        ortho, det = _rotation_defects(R)
    ok = np.isfinite(R).all(axis=(1, 2)) & (ortho <= tol) & (np.abs(det - 1.0) <= tol)
    bad = np.flatnonzero(~ok)
    return int(bad[0]) if bad.size else None


def matrix_from_rotvec(r) -> np.ndarray:
    """R = exp([r]x) for a rotation vector r (rad), Rodrigues' formula with a series near 0."""
    r = vector3(r, "rotation vector")
    theta = float(np.linalg.norm(r))
    S = skew(r)
    if theta < 1e-6:
        # Taylor terms up to theta^2 keep the result orthogonal to ~1e-18.
        return np.eye(3) + (1.0 - theta**2 / 6.0) * S + (0.5 - theta**2 / 24.0) * (S @ S)
    return (
        np.eye(3)
        + (np.sin(theta) / theta) * S
        + ((1.0 - np.cos(theta)) / theta**2) * (S @ S)
    )


def rotvec_from_matrix(R, check: bool = True) -> np.ndarray:
    """The rotation vector r with exp([r]x) = R and |r| <= pi; robust near 0 and near pi.
    check=False skips the SO(3) validation (for a product of computed rotations)."""
    R = check_rotation(R) if check else np.asarray(R, dtype=float)
    axis_sin = vee(R)  # = sin(theta) * u
    sin_theta = float(np.linalg.norm(axis_sin))
    cos_theta = float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    # atan2 instead of arccos: arccos(cos) loses half the digits near 0 and near pi
    # (an error of 3e-8 rad at theta = pi), atan2 of the two accurate parts does not.
    theta = float(np.arctan2(sin_theta, cos_theta))
    if theta < 1e-6:
        return axis_sin * (1.0 + theta**2 / 6.0)
    if cos_theta > -0.8:
        return axis_sin * (theta / sin_theta)
    # Near pi sin(theta) -> 0: recover u from the symmetric part, u u^T = (R_sym - c I)/(1 - c).
    B = (0.5 * (R + R.T) - cos_theta * np.eye(3)) / (1.0 - cos_theta)
    i = int(np.argmax(np.diag(B)))
    u = B[:, i] / np.sqrt(max(B[i, i], 1e-300))
    u /= np.linalg.norm(u)
    if np.dot(u, axis_sin) < 0.0:
        u = -u
    return theta * u


def matrix_from_cayley(q):
    """R(q) = [(1 - q.q) I + 2 q q^T + 2 [q]x] / (1 + q.q) (docs/math.md §6); numbers or CasADi."""
    if _is_symbolic(q):
        qq = ca.dot(q, q)
        return ((1 - qq) * ca.DM.eye(3) + 2 * ca.mtimes(q, q.T) + 2 * skew(q)) / (1 + qq)
    q = vector3(q, "Cayley vector")
    qq = float(q @ q)
    return ((1.0 - qq) * np.eye(3) + 2.0 * np.outer(q, q) + 2.0 * skew(q)) / (1.0 + qq)


def cayley_from_matrix(R) -> np.ndarray:
    """The Cayley (Gibbs) vector q = tan(theta/2) u of eq (26); ValueError at theta >= pi."""
    R = check_rotation(R)
    # [q]x = (R - I)(R + I)^-1 (eq 26); R + I is singular exactly at theta = pi.
    A = R + np.eye(3)
    if np.linalg.cond(A) > 1e10:
        raise ValueError("rotation of pi rad has no Cayley vector (R + I is singular)")
    return vee((R - np.eye(3)) @ np.linalg.inv(A))


def rotation_angle(R) -> float:
    """Angle (rad, in [0, pi]) of a rotation matrix."""
    return float(np.linalg.norm(rotvec_from_matrix(R)))


@dataclass(frozen=True)
class Pose:
    """Rigid pose: R (3, 3) maps camera axes to the parent frame, t (3,) is the camera centre."""

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        R = np.array(self.R, dtype=float)
        object.__setattr__(self, "R", check_rotation(R.reshape(3, 3) if R.size == 9 else R))
        object.__setattr__(self, "t", vector3(np.array(self.t, dtype=float), "pose t"))

    @classmethod
    def identity(cls) -> "Pose":
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_rotvec(cls, rotvec, t) -> "Pose":
        return cls(matrix_from_rotvec(rotvec), t)

    def matrix(self) -> np.ndarray:
        """The (4, 4) homogeneous transform parent_from_camera."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T


@dataclass(frozen=True)
class PoseView:
    """(R, t) of a pose already known to be one (a row of checked arrays, a recorded step),
    read like a Pose without validating it again (R (3, 3), t (3,))."""

    R: np.ndarray
    t: np.ndarray


def compose(a: Pose, b: Pose) -> Pose:
    """a ∘ b: the pose b, given in frame a, expressed in a's parent frame."""
    return Pose(a.R @ b.R, a.t + a.R @ b.t)


def invert(a: Pose) -> Pose:
    """The parent frame's pose in the camera frame of a."""
    return Pose(a.R.T, -a.R.T @ a.t)


def relative(a: Pose, b: Pose) -> Pose:
    """Pose of b in the frame of a (both in the same parent): invert(a) ∘ b."""
    return compose(invert(a), b)


def camera_from_parent(pose: Pose, P) -> np.ndarray:
    """Camera coordinates R^T (P - t) of parent-frame points P, shape (3,) or (n, 3)."""
    P = np.asarray(P, dtype=float)
    return (P - pose.t) @ pose.R


# --- many poses at once: R (k, 3, 3), t (k, 3) arrays instead of k Pose objects -------------------

def compose_arrays(Ra, ta, Rb, tb) -> tuple[np.ndarray, np.ndarray]:
    """``compose`` of poses given as arrays, R (k, 3, 3) and t (k, 3); either side may be one
    pose, R (3, 3) and t (3,). Returns (R (k, 3, 3), t (k, 3)), or one pose when both are."""
    Ra, ta, Rb, tb = (np.asarray(x, dtype=float) for x in (Ra, ta, Rb, tb))
    if Ra.ndim == 2:  # one pose a: a single matrix product for every t_b (row vectors)
        return Ra @ Rb, tb @ Ra.T + ta
    return Ra @ Rb, (Ra @ tb[..., None])[..., 0] + ta


def camera_from_parent_arrays(R, t, P) -> np.ndarray:
    """``camera_from_parent`` at k poses R (k, 3, 3), t (k, 3) of the parent-frame points
    P (n, 3): (k, n, 3), row k = (P - t_k) R_k; one pose R (3, 3), t (3,) gives (1, n, 3)."""
    R, t = _stacked(R, t)
    return (np.asarray(P, dtype=float)[None] - t[:, None]) @ R


def parent_from_camera_arrays(R, t, P) -> np.ndarray:
    """Camera-frame points P (n, 3) in the parent frame at k poses R (k, 3, 3), t (k, 3):
    (k, n, 3), row k = P R_k^T + t_k (the inverse of ``camera_from_parent_arrays``); one pose
    gives (1, n, 3)."""
    R, t = _stacked(R, t)
    return np.asarray(P, dtype=float) @ np.swapaxes(R, -1, -2) + t[:, None]


def _stacked(R, t) -> tuple[np.ndarray, np.ndarray]:
    """R (k, 3, 3), t (k, 3) from k poses or from one, R (3, 3) and t (3,)."""
    return np.asarray(R, dtype=float).reshape(-1, 3, 3), np.asarray(t, dtype=float).reshape(-1, 3)


def motion_from_twist(twist, dt: float) -> Pose:
    """exp(dt [xi]) in SE(3): the displacement after moving with body twist (v, w) for dt."""
    xi = np.asarray(twist, dtype=float)
    if xi.size != 6 or not np.all(np.isfinite(xi)) or not np.isfinite(dt):
        raise ValueError(f"twist must be 6 finite numbers (v, w) and dt finite, got {twist!r}, {dt!r}")
    xi = xi.reshape(6) * dt
    v, w = xi[:3], xi[3:]
    theta = float(np.linalg.norm(w))
    W = skew(w)
    if theta < 1e-6:
        V = np.eye(3) + 0.5 * W + (W @ W) / 6.0
    else:
        V = (
            np.eye(3)
            + ((1.0 - np.cos(theta)) / theta**2) * W
            + ((theta - np.sin(theta)) / theta**3) * (W @ W)
        )
    return Pose(matrix_from_rotvec(w), V @ v)


def integrate_twist(pose: Pose, twist, dt: float) -> Pose:
    """Pose after moving for dt with the constant camera-frame twist (v, w) (exact on SE(3))."""
    return compose(pose, motion_from_twist(twist, dt))


def pose_error(a: Pose, b: Pose) -> tuple[float, float]:
    """(rotation error in degrees, translation error in length units) between two poses."""
    return (
        float(np.degrees(rotation_angle(a.R.T @ b.R))),
        float(np.linalg.norm(a.t - b.t)),
    )
