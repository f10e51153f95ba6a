"""Independent robot models for the tests: numpy DH tables of the UR5 and the Panda from their
published parameters, their Jacobian by central differences, the UR5's closed-form
shoulder-pan angle (no vsplan, no URDF), and the joint limits of a shipped URDF read with
ElementTree (not vsplan's loader)."""

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROBOTS = Path(__file__).resolve().parents[1] / "vsplan" / "robots"


def urdf_limits(model: str) -> dict:
    """joint name -> (lower, upper, velocity) (rad, rad/s) of the revolute joints of the
    shipped vsplan/robots/<model>.urdf, in file order."""
    out = {}
    for j in ET.parse(ROBOTS / f"{model}.urdf").getroot().iter("joint"):
        if j.get("type") == "revolute":
            lim = j.find("limit")
            out[j.get("name")] = tuple(float(lim.get(k)) for k in ("lower", "upper", "velocity"))
    return out


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _tr(x, y, z):
    T = np.eye(4)
    T[:3, 3] = x, y, z
    return T


def ur5_dh(q):
    """UR5, standard DH (Universal Robots' published table; d1 = 0.089159 as in the URDF)."""
    d = [0.089159, 0, 0, 0.10915, 0.09465, 0.0823]
    a = [0, -0.425, -0.39225, 0, 0, 0]
    alpha = [np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0]
    T = np.eye(4)
    for i in range(6):
        T = T @ _rz(q[i]) @ _tr(0, 0, d[i]) @ _tr(a[i], 0, 0) @ _rx(alpha[i])
    return _rz(np.pi) @ T  # URDF base_link = Rz(pi) * the DH base frame


def panda_frames(q):
    """Panda, modified (Craig) DH from Franka's FCI documentation: frames 1..7 and the flange
    (d = 0.107) in panda_link0; frame i's origin is on joint i's axis."""
    a = [0, 0, 0, 0.0825, -0.0825, 0, 0.088, 0]
    d = [0.333, 0, 0.316, 0, 0.384, 0, 0, 0.107]
    alpha = [0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2, 0]
    T, out = np.eye(4), []
    for i, th in enumerate(list(q) + [0.0]):
        T = T @ _rx(alpha[i]) @ _tr(a[i], 0, 0) @ _rz(th) @ _tr(0, 0, d[i])
        out.append(T)
    return out


def panda_dh(q):
    """Panda flange pose in panda_link0 (metres) from the DH table."""
    return panda_frames(q)[-1]


def ur5_shoulder_pan(flange: np.ndarray) -> tuple[float, float]:
    """Both closed-form q1 of a UR5 tool0 pose in base_link (metres): Hawkins' analytic IK,
    q1 = atan2(p05) +- acos(d4 / |p05_xy|) + pi/2 in the DH base (= Rz(-pi) base_link)."""
    T = _rz(-np.pi) @ flange
    p05 = T[:3, 3] - 0.0823 * T[:3, 2]
    psi = np.arctan2(p05[1], p05[0])
    phi = np.arccos(0.10915 / np.hypot(p05[0], p05[1]))
    return psi + phi + np.pi / 2, psi - phi + np.pi / 2


def dh_jacobian(dh, q, h=1e-6) -> np.ndarray:
    """Geometric Jacobian [v; omega] of a DH flange pose by central differences (metres)."""
    J = np.zeros((6, len(q)))
    for k in range(len(q)):
        e = np.zeros(len(q))
        e[k] = h
        A, B = dh(q + e), dh(q - e)
        J[:3, k] = (A[:3, 3] - B[:3, 3]) / (2 * h)
        J[3:, k] = Rotation.from_matrix(A[:3, :3] @ B[:3, :3].T).as_rotvec() / (2 * h)
    return J
