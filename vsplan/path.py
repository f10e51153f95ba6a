"""Polynomial camera path with fixed ends (eqs 25-27, docs/design.md §7).

In the planning frame F° the camera pose at path parameter w in [0, 1] is

    q(w) = w q_f + w (1 - w) P(w),        P(w) = sum_k a_k w^k,  k = 0 .. d_r - 2
    t(w) = w t_f + w (1 - w) L Q(w),      Q(w) = sum_k b_k w^k,  k = 0 .. d_t - 2

with q the Cayley vector (R(q) by docs/math.md §6) and L a length scale. The ends q(0) = 0,
t(0) = 0, q(1) = q_f, t(1) = t_f hold for any coefficients (eq 27), and all-zero coefficients
give the straight line. Derivatives in w are taken by CasADi AD where needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .geometry import matrix_from_cayley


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


def cayley_at(w, q_f, a):
    """Cayley vector q(w) (3,) of the path."""
    return w * q_f + w * (1 - w) * _poly(a, w)


def translation_at(w, t_f, b, length):
    """Camera centre t(w) (3,) in F°."""
    return w * t_f + w * (1 - w) * length * _poly(b, w)


def pose_at(shape: PathShape, w, x, q_f, t_f, length):
    """(R(w), t(w)) of the path with coefficients x: CasADi expressions (or DM for numbers)."""
    a, b = shape.split(x)
    return matrix_from_cayley(cayley_at(w, q_f, a)), translation_at(w, t_f, b, length)


def length_objective(shape: PathShape, x, q_f, t_f, length):
    """Integral over [0, 1] of |q'|^2 + |t'|^2 / L^2 (docs/design.md §7), exact Gauss-Legendre."""
    n = shape.degree_rotation + shape.degree_translation  # exact for the squared derivatives
    nodes, weights = np.polynomial.legendre.leggauss(n)
    w = ca.SX.sym("w")
    a, b = shape.split(x)
    dq = ca.jacobian(cayley_at(w, q_f, a), w)
    dt = ca.jacobian(translation_at(w, t_f, b, length), w)
    integrand = ca.Function("integrand", [w, x, q_f, t_f, length],
                            [ca.sumsqr(dq) + ca.sumsqr(dt) / length**2])
    total = 0
    for node, weight in zip(0.5 * (nodes + 1), 0.5 * weights):
        total += weight * integrand(node, x, q_f, t_f, length)
    return total
