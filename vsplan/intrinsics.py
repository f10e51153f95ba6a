"""Joint estimate of both camera poses and the intrinsics fx, fy, cx, cy (docs/estimation.md).

Input: one pixel measurement per view (``imaging.measure_pixels`` layout: sphere centroid and
moments, point pixel), its noise covariance, the believed K and starting poses. One damped
Gauss-Newton (Levenberg-Marquardt) fit over (pose of F°, pose of F*, fx, fy, cx, cy; skew
kept) minimises |W (p(pose, k) - p_meas)|^2 + |(k - k_est) / sigma_prior|^2, with W the
whitening of the covariance, so every row counts by its own noise. p is the one image model
(``Entity.image_expr`` then ``camera.pixel_ellipse_expr``) and its derivatives are CasADi AD.
At the optimum, the information the data give about k once the poses are
marginalised (a Schur complement, in units of the prior std) decides observability: below
``MIN_INFORMATION_SV`` in some direction the data cannot support K and the caller keeps it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from . import features
from .camera import intrinsics_matrix, intrinsics_vector, pixel_ellipse_expr, pixel_point_expr
from .geometry import Pose, camera_from_parent, integrate_twist
from .target import Target

# A direction of k whose data-only std exceeds half the prior std is not observable: there the
# fitted K would mostly echo the prior (or noise), so the estimate falls back to fixed K.
MIN_INFORMATION_SV = 2.0
# Whitened residuals this many times the noise model's say that the model does not fit (a
# wrong minimum whose pixel residual is small, or a noise model far from the images).
MAX_RMS_WHITENED = 3.0
NAMES = ("fx", "fy", "cx", "cy")


@dataclass(frozen=True)
class JointFit:
    """Result of the joint fit: both poses (world), K, their uncertainty and observability."""

    initial: Pose
    desired: Pose
    K: np.ndarray  # (3, 3) refined intrinsics
    converged: bool
    reason: str
    iterations: int
    residual_px: float  # worst centroid / point / RMS-semi-axis residual, px
    rms_whitened: float  # RMS of the noise-whitened data residual (about 1 when the model fits)
    std: np.ndarray  # posterior std of (fx, fy, cx, cy), px (prior included)
    data_std: np.ndarray  # the same from the data alone (inf when unobservable)
    singular_values: np.ndarray  # of the data's information about k, prior-std units
    correlation_fx_fy: float

    @property
    def observable(self) -> bool:
        return bool(self.singular_values.min() >= MIN_INFORMATION_SV)

    def to_dict(self) -> dict:
        return {
            "converged": self.converged, "reason": self.reason, "iterations": self.iterations,
            "residual_px": self.residual_px, "rms_whitened": self.rms_whitened,
            "K_refined": self.K.tolist(),
            "std_px": dict(zip(NAMES, self.std.tolist())),
            "data_std_px": dict(zip(NAMES, self.data_std.tolist())),
            "singular_values": self.singular_values.tolist(),
            "condition": condition(self.singular_values),
            "correlation_fx_fy": self.correlation_fx_fy,
        }


def condition(sv: np.ndarray) -> float:
    """Ratio of the largest to the smallest singular value (inf when one is 0)."""
    return float(sv.max() / sv.min()) if sv.min() > 0 else float("inf")


@lru_cache(maxsize=64)
def _pixel_model(kinds_radii: tuple) -> ca.Function:
    """casadi.Function (C (n x 3) camera-frame centres, k (5,)) -> (p, dp/dxi (m x 6), dp/dk (m x 4)).

    xi is the camera twist (v, w): dc/dxi = [-I, [c]x] (features.interaction_expr).
    """
    C, k = ca.SX.sym("C", len(kinds_radii), 3), ca.SX.sym("k", 5)
    rows, rows_xi = [], []
    for i, (cls, r) in enumerate(kinds_radii):
        to_px = pixel_ellipse_expr if cls.image_size == 5 else pixel_point_expr

        def expr(c, rad, cls=cls, to_px=to_px):
            return to_px(k, cls.image_expr(c, rad))

        c = C[i, :].T
        rows.append(expr(c, r))
        rows_xi.append(features.interaction_expr(expr, c, r))
    p = ca.vertcat(*rows)
    return ca.Function("pixel_model", [C, k], [p, ca.vertcat(*rows_xi), ca.jacobian(p, k[:4])])


def pixel_model(target: Target, pose: Pose, k) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Model pixel measurement (m,), d/dtwist (m, 6), d/d(fx, fy, cx, cy) (m, 4) at a world pose.

    None if an entity is not in front of the camera. k = (fx, fy, cx, cy, s).
    """
    C = camera_from_parent(pose, target.centers)
    if not np.all(C[:, 2] > target.radii):
        return None
    f = _pixel_model(tuple((type(e), float(e.radius)) for e in target.entities))
    p, Jxi, Jk = f(C, np.asarray(k, dtype=float))
    return np.array(p).reshape(-1), np.array(Jxi), np.array(Jk)


def whitening(cov: np.ndarray) -> np.ndarray:
    """W with W cov W^T = I (inverse Cholesky factor); ValueError if cov is not positive definite."""
    try:
        return np.linalg.inv(np.linalg.cholesky(cov))
    except np.linalg.LinAlgError:
        raise ValueError("the measurement covariance is not positive definite "
                         "(noise std_px = 0 cannot weigh the residuals)") from None


def pixel_residual_px(target: Target, d: np.ndarray, p: np.ndarray) -> float:
    """Worst residual in px: centroids and points as they are, the moments as the change of the
    RMS semi-axis sqrt(2 tr N) (d = model - measured, p = measured)."""
    worst = 0.0
    for e, sl in zip(target.entities, target.image_slices()):
        r, q = d[sl], p[sl]
        worst = max(worst, float(np.max(np.abs(r[:2]))))
        if e.image_size == 5:
            a = 2.0 * (q[2] + q[4])
            worst = max(worst, abs(np.sqrt(max(a + 2.0 * (r[2] + r[4]), 0.0)) - np.sqrt(a)))
    return worst


def _information(J: np.ndarray, sigma_k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(data-only covariance of k, px^2; singular values of the k-information, prior units).

    J: whitened data Jacobian, columns (twist F°, twist F*, fx, fy, cx, cy). The poses are
    marginalised: S = Hkk - Hkp Hpp^+ Hpk (Schur complement), scaled by the prior std.
    """
    H = J.T @ J
    Hpp, Hpk, Hkk = H[:12, :12], H[:12, 12:], H[12:, 12:]
    S = Hkk - Hpk.T @ np.linalg.pinv(Hpp, rcond=1e-12) @ Hpk
    Ss = S * np.outer(sigma_k, sigma_k)
    ev = np.clip(np.linalg.eigvalsh(0.5 * (Ss + Ss.T)), 0.0, None)
    sv = np.sqrt(ev)[::-1]
    if sv.min() <= 1e-12 * max(sv.max(), 1e-300):
        return np.full((4, 4), np.inf), sv
    return np.linalg.inv(S), sv


@dataclass(frozen=True)
class _State:
    initial: Pose
    desired: Pose
    k: np.ndarray  # (5,)


def _evaluate(target, views, Ws, k0, sigma_k, st: _State):
    """(whitened residual incl. prior, Jacobian (rows x 16), data rows, raw residuals) or None."""
    rows, Js, raws = [], [], []
    for j, (pose, (p_meas, _)) in enumerate(zip((st.initial, st.desired), views)):
        m = pixel_model(target, pose, st.k)
        if m is None:
            return None
        p, Jxi, Jk = m
        W = Ws[j]
        Jv = np.zeros((p.size, 16))
        Jv[:, 6 * j:6 * j + 6] = W @ Jxi
        Jv[:, 12:] = W @ Jk
        rows.append(W @ (p - p_meas))
        Js.append(Jv)
        raws.append(p - p_meas)
    rows.append((st.k[:4] - k0[:4]) / sigma_k)
    Jp = np.zeros((4, 16))
    Jp[:, 12:] = np.diag(1.0 / sigma_k)
    Js.append(Jp)
    e, J = np.concatenate(rows), np.vstack(Js)
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(J))):
        return None
    return e, J, e.size - 4, raws


def _step(st: _State, dx: np.ndarray) -> _State:
    k = st.k.copy()
    k[:4] += dx[12:]
    return _State(integrate_twist(st.initial, dx[:6], 1.0),
                  integrate_twist(st.desired, dx[6:12], 1.0), k)


def fit_joint(target: Target, views, K_estimated, initial: Pose, desired: Pose,
              prior_pct: float = 5.0, max_iter: int = 200, accept_px: float = 3.0,
              damping: float = 1e-3) -> JointFit:
    """Fit (F°, F*, fx, fy, cx, cy) to views = ((p_meas, cov) at F°, (p_meas, cov) at F*).

    p_meas: pixel measurement (Target.image_slices layout); cov: its covariance (px, px^2).
    initial, desired: starting poses (world). prior: k ~ N(k_est, (prior_pct % of |k_est|)^2).
    Converged: stationary (or at tolerance) with the worst pixel residual <= accept_px.
    """
    k0 = intrinsics_vector(K_estimated)
    sigma_k = 0.01 * prior_pct * np.maximum(np.abs(k0[:4]), 1.0)
    views = [(np.asarray(p, dtype=float), np.asarray(c, dtype=float)) for p, c in views]
    Ws = [whitening(c) for _, c in views]
    st = _State(initial, desired, k0.copy())
    out = _evaluate(target, views, Ws, k0, sigma_k, st)
    if out is None:
        raise ValueError("the start poses do not see every entity in front of the camera")
    e, J, nd, raws = out
    cost, mu, n, status = float(e @ e), damping, 0, "iteration limit"
    while n < max_iter:
        g, H = J.T @ e, J.T @ J
        D = np.diag(np.maximum(np.diag(H), 1e-12 * max(np.max(np.diag(H)), 1e-300)))
        kept = None
        for _ in range(40):  # mu grows tenfold per rejected step: 40 tries span 1e40
            try:
                dx = -np.linalg.solve(H + mu * D, g)
            except np.linalg.LinAlgError:
                mu *= 10.0
                continue
            cand = _step(st, dx)
            new = _evaluate(target, views, Ws, k0, sigma_k, cand)
            if new is not None and float(new[0] @ new[0]) < cost:
                kept = (cand, new)
                break
            mu *= 10.0
        if kept is None:
            status = "stationary"
            break
        st, (e, J, nd, raws) = kept
        new_cost = float(e @ e)
        decrease = (cost - new_cost) / max(cost, 1e-300)
        cost, n, mu = new_cost, n + 1, max(mu / 10.0, 1e-15)
        if decrease < 1e-14 or cost < 1e-28:
            status = "stationary"
            break
    res = max(pixel_residual_px(target, d, p) for d, (p, _) in zip(raws, views))
    rms = float(np.sqrt(np.mean(e[:nd] ** 2)))
    if status == "iteration limit":
        converged, reason = False, f"iteration limit {max_iter} reached, residual {res:.3g} px"
    elif res > accept_px:
        converged, reason = False, f"local minimum, residual {res:.3g} px > {accept_px:g} px"
    elif rms > MAX_RMS_WHITENED:
        converged, reason = False, (f"residuals {rms:.3g} x the noise model's (> "
                                    f"{MAX_RMS_WHITENED:g}): the model does not fit")
    else:
        converged, reason = True, f"least-squares minimum, residual {res:.3g} px <= {accept_px:g} px"
    data_cov, sv = _information(J[:nd], sigma_k)
    try:
        post = np.linalg.inv(J.T @ J)[12:, 12:]
    except np.linalg.LinAlgError:
        post = np.full((4, 4), np.inf)
    std = np.sqrt(np.clip(np.diag(post), 0.0, None))
    corr = float(post[0, 1] / (std[0] * std[1])) if np.all(np.isfinite(std[:2])) else float("nan")
    return JointFit(st.initial, st.desired, intrinsics_matrix(st.k), converged, reason, n, res,
                    rms, std, np.sqrt(np.clip(np.diag(data_cov), 0.0, None)), sv, corr)

