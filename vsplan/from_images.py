"""Measured features of both views from the scenario's two images (issue #14).

``measure_images(scenario)`` reads the images at F° and F*, detects every entity
(vsplan.detect) and returns, per view, the stacked pixel measurement the estimator takes
(``estimation.estimate_from_pixels``, entity order) with what was detected for the report and
the figures; ``estimate_from_images`` runs the estimator on it.

Correspondence. With colours (every entity has one) the colour names the entity. Without
colours (none has one) the n largest saturated blobs are matched to the n entities inside the
fit, view by view:

* targets with a sphere and n <= 6: every assignment of blobs to entities (n! of them) is
  scored by the reprojection residual of its closed-form poses (``closed_form_candidates``);
  the best three are fitted (``fit_view_robust``) and the least residual wins;
* otherwise (n > 6, or points only): from each start (the nominal pose and its orbit starts),
  the blobs are assigned to the projected model by a Hungarian assignment on pixel distance,
  the view fitted, reassigned from the fitted pose, until the assignment is stable.

A second assignment whose converged fit is within ``ambiguity_px`` of the best is reported:
the view is ambiguous (the estimate then does not converge).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .detect import Blob, Detection, DetectionError, Look, check_blob, detect, detect_blobs, \
    read_image
from .estimation import (
    closed_form_candidates, estimate_from_pixels, fit_view_robust, nominal_pose, orbit_candidates,
)
from .geometry import Pose, pose_error, relative
from .imaging import features_from_pixels, pixel_error_matrix
from .scenario import Scenario, ScenarioError
from .target import Target, features_at

VIEWS = ("initial", "desired")
MAX_PERMUTED = 6


@dataclass(frozen=True)
class ViewDetection:
    """One image: its file, the detections in entity order and how they were matched."""

    image: str
    detections: tuple  # Detection per entity
    matching: str  # "colour" | "permutations" | "hungarian"
    ambiguity: str = ""  # why the matching is ambiguous, or ''

    @property
    def pixels(self) -> np.ndarray:
        """The pixel measurement (imaging.measure_pixels layout) the estimator takes."""
        return np.concatenate([d.pixels for d in self.detections])

    def to_dict(self) -> dict:
        return {"image": str(Path(self.image).resolve()), "matching": self.matching, "ambiguity": self.ambiguity,
                "entities": [d.to_dict() for d in self.detections]}


def looks(target: Target) -> list[Look]:
    """The Look of each entity (label, kind, colour) in entity order."""
    return [Look(lab, e.kind, e.color) for lab, e in zip(target.labels, target.entities)]


def _colour_mode(target: Target) -> bool:
    given = [e.color is not None for e in target.entities]
    if any(given) and not all(given):
        missing = [lab for lab, g in zip(target.labels, given) if not g]
        raise ScenarioError("target", f"give a color to every entity or to none; "
                            f"{', '.join(missing)} {'has' if len(missing) == 1 else 'have'} none")
    return all(given)


def _score(target: Target, W, s) -> float:
    """Least reprojection residual (px) of the closed-form poses of an assignment."""
    best = np.inf
    for pose in closed_form_candidates(target, s):
        try:
            best = min(best, float(np.max(np.abs(W @ (features_at(target, pose) - s)))))
        except ValueError:  # an entity behind the camera
            continue
    return best


def _assigned(target, blobs, perm, K_est) -> np.ndarray | None:
    """Stacked features with entity i measured on blob perm[i], or None if a sphere lacks its ellipse."""
    if any(e.kind == "sphere" and blobs[j].center is None for e, j in zip(target.entities, perm)):
        return None
    px = np.concatenate([blobs[j].pixels(e.kind) for e, j in zip(target.entities, perm)])
    return features_from_pixels(target, K_est, px)


def _fit(scenario, s, start, accept_px, ambiguity_px):
    cfg = scenario.estimation
    return fit_view_robust(scenario.target, s, scenario.camera.K_estimated, start, cfg, None,
                           accept_px, "start", True, ambiguity_px)


def _by_permutations(scenario, blobs, start, accept_px, ambiguity_px):
    target, K_est = scenario.target, scenario.camera.K_estimated
    scored = []
    for perm in itertools.permutations(range(len(blobs))):
        s = _assigned(target, blobs, perm, K_est)
        if s is None:
            continue
        W = pixel_error_matrix(target, K_est, s)
        scored.append((_score(target, W, s), perm, s))
    scored.sort(key=lambda x: x[0])
    return [(perm, _fit(scenario, s, start, accept_px, ambiguity_px))
            for score, perm, s in scored[:3] if np.isfinite(score)]


def _cost(target, blobs, pose, K_est) -> np.ndarray:
    """(n, n) squared pixel distance between each entity's model image and each blob."""
    from .camera import pixel_from_normalized

    f = features_at(target, pose)
    cost = np.zeros((len(target.entities), len(blobs)))
    for i, (e, sl) in enumerate(zip(target.entities, target.feature_slices())):
        uv = pixel_from_normalized(K_est, f[sl][:2])
        for j, b in enumerate(blobs):
            c = b.center if e.kind == "sphere" and b.center is not None else b.centroid
            cost[i, j] = np.sum((uv - c) ** 2) + (1e12 if e.kind == "sphere" and b.center is None
                                                   else 0.0)
    return cost


def _by_hungarian(scenario, blobs, start, accept_px, ambiguity_px):
    from scipy.optimize import linear_sum_assignment

    target, K_est = scenario.target, scenario.camera.K_estimated
    out = []
    for pose in [start, *orbit_candidates(target, start)]:
        perm, fit = None, None
        for _ in range(5):
            try:
                rows, cols = linear_sum_assignment(_cost(target, blobs, pose, K_est))
            except ValueError:  # the start does not see every entity
                break
            new = tuple(int(c) for c in cols[np.argsort(rows)])
            if new == perm:
                break
            perm = new
            s = _assigned(target, blobs, perm, K_est)
            if s is None:
                break
            fit = _fit(scenario, s, pose, accept_px, ambiguity_px)
            if not fit.converged:
                break
            pose = fit.pose
        if fit is not None:
            out.append((perm, fit))
    return out


def match_blobs(scenario: Scenario, blobs: list[Blob], start: Pose, image: str,
                accept_px: float, ambiguity_px: float) -> tuple[ViewDetection, Pose]:
    """Assign blobs to the target's entities inside the fit (module docstring); the
    ViewDetection and the fitted camera pose (world)."""
    target = scenario.target
    small = len(target.spheres) > 0 and len(blobs) <= MAX_PERMUTED
    tried = (_by_permutations if small else _by_hungarian)(scenario, blobs, start, accept_px,
                                                          ambiguity_px)
    good = sorted((t for t in tried if t[1].converged), key=lambda t: t[1].residual_px)
    if not good:
        raise DetectionError(f"{image}: no assignment of the {len(blobs)} blobs to the target's "
                             "entities fits (give the entities colours)")
    perm, best = good[0]
    ambiguity = ""
    for p, f in good[1:]:
        if p != perm and f.residual_px <= best.residual_px + ambiguity_px:
            ambiguity = (f"{image}: two assignments of blobs to entities fit within "
                         f"{ambiguity_px:g} px ({best.residual_px:.3g} and {f.residual_px:.3g} "
                         "px); give the entities colours")
            break
    dets = []
    for lk, j in zip(looks(target), perm):
        check_blob(blobs[j], lk, image)
        dets.append(Detection(lk, blobs[j]))
    return (ViewDetection(image, tuple(dets), "permutations" if small else "hungarian", ambiguity),
            best.pose)


def estimate_from_images(scenario: Scenario, views: dict, **options):
    """Estimate F* in F° from the detected views (estimation.estimate_from_pixels, options
    passed on); errors against the true poses when the scenario has them; an ambiguous
    matching of blobs to entities makes the estimate not converged."""
    from dataclasses import replace

    est = estimate_from_pixels(scenario, views["initial"].pixels, views["desired"].pixels,
                               measurement="images", **options)
    if scenario.has_truth:
        rot, trans = pose_error(relative(scenario.initial, scenario.desired), est.relative)
        est = replace(est, rotation_error_deg=rot, translation_error=trans)
    ambiguous = [v.ambiguity for v in views.values() if v.ambiguity]
    if ambiguous and est.converged:
        est = replace(est, converged=False, reason="; ".join(ambiguous))
    return est


def measure_images(scenario: Scenario, accept_px: float | None = None,
                   ambiguity_px: float | None = None) -> dict[str, ViewDetection]:
    """{'initial': ViewDetection, 'desired': ...} from scenario.images; DetectionError.

    accept_px / ambiguity_px: as in estimation.estimate_relative_pose (same defaults), used to
    judge the fits of the correspondence search when entities have no colours.
    """
    if scenario.images is None:
        raise ValueError("the scenario names no images")
    cam = scenario.camera
    colour = _colour_mode(scenario.target)
    noise = cam.noise
    accept_px = 3.0 * noise.clip_px + 2.0 if accept_px is None else accept_px
    ambiguity_px = max(2.0 * noise.std_px, 0.5) if ambiguity_px is None else ambiguity_px
    imgs = {v: read_image(p, (cam.width, cam.height)) for v, p in zip(VIEWS, scenario.images)}
    out = {}
    if colour:
        for v, p in zip(VIEWS, scenario.images):
            dets = detect(imgs[v], looks(scenario.target), p)
            out[v] = ViewDetection(p, tuple(dets), "colour")
        return out
    n = len(scenario.target.entities)
    start = scenario.desired if scenario.desired is not None else nominal_pose(scenario.target)
    for v in ("desired", "initial"):  # F° starts from the F* fit, as the estimator does
        p = scenario.images[VIEWS.index(v)]
        blobs = detect_blobs(imgs[v], n, p)
        out[v], start = match_blobs(scenario, blobs, start, p, accept_px, ambiguity_px)
    return {v: out[v] for v in VIEWS}
