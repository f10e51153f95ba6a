"""Polynomial camera path with fixed ends (eqs 25-27, docs/design.md §7), about a pivot rotation.

In the planning frame F° the camera pose at path parameter w in [0, 1] is

    R(w) = R_p Cay(q(w)),  q(w) = (1 - w) q_0 + w q_f + w (1 - w) P(w),  P(w) = sum_k a_k w^k
    t(w) = w t_f + w (1 - w) L Q(w),                                    Q(w) = sum_k b_k w^k

with q the Cayley vector relative to the pivot R_p (Cay by docs/math.md §6), k = 0 .. d - 2
and L a length scale. The ends R(0) = I, t(0) = 0, R(1) = R_f, t(1) = t_f hold for any
coefficients (eq 27), and all-zero coefficients give the straight line (a geodesic in
rotation). The paper's form is R_p = I, q_0 = 0; its |q_f| = tan(theta/2) is unbounded as the
turn theta -> 180 deg, so ``geodesic_pivot`` puts R_p halfway along the turn, which gives
|q_0| = |q_f| = tan(theta/4) <= 1 for every turn up to 180 deg inclusive.
Derivatives in w are taken by CasADi AD where needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .geometry import matrix_from_cayley, matrix_from_rotvec, rotvec_from_matrix


@dataclass(frozen=True)
class Pivot:
    """Pivot rotation R (3, 3) of a path in F° and the Cayley vectors q_0, q_f of its ends
    relative to it: R Cay(q_0) = I, R Cay(q_f) = R_f (docs/math.md §6)."""

    R: np.ndarray
    q_0: np.ndarray
    q_f: np.ndarray
    turn_deg: float  # rotation angle of the path's straight line, I to R_f (deg)
    long_way: bool = False  # turning by 2 pi - theta about -u instead of theta about u

    def to_dict(self) -> dict:
        return {"rotvec": rotvec_from_matrix(self.R).tolist(), "R": self.R.tolist(),
                "q_start": self.q_0.tolist(), "q_end": self.q_f.tolist(),
                "turn_deg": self.turn_deg, "long_way": self.long_way}


def geodesic_pivot(R_f, long_way: bool = False) -> Pivot:
    """Pivot halfway along the turn from I to R_f = exp(theta [u]x): R_p = exp(theta/2 [u]x),
    q_0 = -tan(theta/4) u, q_f = tan(theta/4) u; `long_way` turns by 2 pi - theta about -u.

    At theta = pi both directions are geodesics (u is defined up to its sign)."""
    r = rotvec_from_matrix(np.asarray(R_f, float))
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        u = np.array([0.0, 0.0, 1.0])
    else:
        u = r / theta
    if long_way:
        theta, u = 2 * np.pi - theta, -u
    q = np.tan(theta / 4) * u
    return Pivot(matrix_from_rotvec(0.5 * theta * u), -q, q, float(np.degrees(theta)), long_way)


@dataclass(frozen=True)
class PathShape:
    """Polynomial degrees of q(w) and t(w) (>= 1; 1 is the straight line)."""

    degree_rotation: int = 4
    degree_translation: int = 4

    def __post_init__(self):
        if self.degree_rotation < 1 or self.degree_translation < 1:
            raise ValueError("path degrees must be >= 1")

    @property
    def n_rot(self) -> int:
        """Number of free 3-vectors a_k of the rotation."""
        return self.degree_rotation - 1

    @property
    def n_trans(self) -> int:
        """Number of free 3-vectors b_k of the translation."""
        return self.degree_translation - 1

    @property
    def size(self) -> int:
        """Number of scalar decision variables."""
        return 3 * (self.n_rot + self.n_trans)

    def split(self, x):
        """Coefficient vector (size,) -> (a (3, n_rot), b (3, n_trans)), column k = a_k."""
        na = 3 * self.n_rot
        return ca.reshape(x[:na], 3, self.n_rot), ca.reshape(x[na:], 3, self.n_trans)


def _poly(coeffs, w):
    """sum_k coeffs[:, k] w^k (Horner), coeffs (3, n); zero when n = 0."""
    out = ca.DM.zeros(3, 1)
    for k in reversed(range(coeffs.shape[1])):
        out = out * w + coeffs[:, k]
    return out


def cayley_at(w, q_f, a, q_0=None):
    """Cayley vector q(w) (3,) of the path, relative to its pivot (q(0) = q_0, default 0)."""
    q = w * q_f + w * (1 - w) * _poly(a, w)
    return q if q_0 is None else q + (1 - w) * q_0


def translation_at(w, t_f, b, length):
    """Camera centre t(w) (3,) in F°."""
    return w * t_f + w * (1 - w) * length * _poly(b, w)


def pose_at(shape: PathShape, w, x, q_f, t_f, length, q_0=None, pivot=None):
    """(R(w), t(w)) of the path with coefficients x: CasADi expressions (or DM for numbers).

    pivot (3, 3) and q_0: the pivot rotation and start Cayley vector (default I and 0)."""
    a, b = shape.split(x)
    R = matrix_from_cayley(cayley_at(w, q_f, a, q_0))
    return (R if pivot is None else ca.mtimes(pivot, R)), translation_at(w, t_f, b, length)


def length_objective(shape: PathShape, x, q_f, t_f, length, q_0=None):
    """Integral over [0, 1] of |q'|^2 + |t'|^2 / L^2 (docs/design.md §7), exact Gauss-Legendre."""
    n = shape.degree_rotation + shape.degree_translation  # exact for the squared derivatives
    nodes, weights = np.polynomial.legendre.leggauss(n)
    w, xs, qf, q0, tf, L = (ca.SX.sym(k, m) for k, m in
                            (("w", 1), ("x", shape.size), ("q_f", 3), ("q_0", 3), ("t_f", 3), ("L", 1)))
    a, b = shape.split(xs)
    dq = ca.jacobian(cayley_at(w, qf, a, q0), w)
    dt = ca.jacobian(translation_at(w, tf, b, L), w)
    integrand = ca.Function("integrand", [w, xs, qf, q0, tf, L],
                            [ca.sumsqr(dq) + ca.sumsqr(dt) / L**2])
    q_0 = ca.DM.zeros(3) if q_0 is None else q_0
    total = 0
    for node, weight in zip(0.5 * (nodes + 1), 0.5 * weights):
        total += weight * integrand(node, x, q_f, q_0, t_f, length)
    return total
