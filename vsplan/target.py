"""Target entities (spheres and points) behind one small protocol, and stacked features.

An entity is a centre and a radius in the world frame plus an image feature. A point is a
sphere of radius 0 for everything geometric (depth, field of view, occlusion cones, docs/math.md
§4: "setting r2 = 0 gives the point test"), so constraint code never switches on the type;
only ``feature_expr`` differs. Adding a primitive means adding one such class.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, ClassVar, Protocol

import casadi as ca
import numpy as np

from . import features
from .geometry import Pose, camera_from_parent, vector3


class Entity(Protocol):
    kind: ClassVar[str]
    feature_size: ClassVar[int]
    feature_expr: ClassVar[Callable]
    image_size: ClassVar[int]  # what an image measures: ellipse [xc, yc, n20, n11, n02] or (x, y)
    image_expr: ClassVar[Callable]
    center: np.ndarray  # world frame
    radius: float


@dataclass(frozen=True)
class Sphere:
    """A target sphere: centre (3,) in the world frame and radius (> 0), scenario units.

    color: RGB in [0, 1] as seen in images (vsplan.detect), or None.
    """

    center: np.ndarray
    radius: float
    color: tuple | None = None
    kind: ClassVar[str] = "sphere"
    feature_size: ClassVar[int] = 3
    feature_expr: ClassVar[Callable] = staticmethod(features.sphere_feature_expr)
    image_size: ClassVar[int] = 5
    image_expr: ClassVar[Callable] = staticmethod(features.sphere_ellipse_expr)

    def __post_init__(self):
        object.__setattr__(self, "center", vector3(self.center, "sphere centre"))
        r = float(self.radius)
        if not (np.isfinite(r) and r > 0):
            raise ValueError(f"sphere radius must be > 0, got {self.radius!r}")
        object.__setattr__(self, "radius", r)


@dataclass(frozen=True)
class Point:
    """A target point (3,) in the world frame; radius 0 by definition.

    color: RGB in [0, 1] of its image marker, size_px: the marker's diameter (px), or None.
    """

    center: np.ndarray
    radius: float = 0.0
    color: tuple | None = None
    size_px: float | None = None
    kind: ClassVar[str] = "point"
    feature_size: ClassVar[int] = 2
    feature_expr: ClassVar[Callable] = staticmethod(features.point_feature_expr)
    image_size: ClassVar[int] = 2
    image_expr: ClassVar[Callable] = staticmethod(features.point_feature_expr)

    def __post_init__(self):
        object.__setattr__(self, "center", vector3(self.center, "point"))
        object.__setattr__(self, "radius", 0.0)


@dataclass(frozen=True)
class Target:
    """An ordered collection of entities: spheres first, then points (the feature order)."""

    spheres: tuple[Sphere, ...] = ()
    points: tuple[Point, ...] = ()
    entities: tuple = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "spheres", tuple(self.spheres))
        object.__setattr__(self, "points", tuple(self.points))
        object.__setattr__(self, "entities", self.spheres + self.points)

    @property
    def labels(self) -> list[str]:
        """Entity names used in reports: sphere[i], point[j]."""
        return [f"sphere[{i}]" for i in range(len(self.spheres))] + [
            f"point[{j}]" for j in range(len(self.points))
        ]

    @property
    def centers(self) -> np.ndarray:
        """(n, 3) world-frame centres in entity order."""
        return np.array([e.center for e in self.entities]).reshape(-1, 3)

    @property
    def radii(self) -> np.ndarray:
        """(n,) radii in entity order (0 for points)."""
        return np.array([e.radius for e in self.entities], dtype=float)

    @property
    def feature_size(self) -> int:
        return sum(e.feature_size for e in self.entities)

    def feature_slices(self) -> list[slice]:
        """Slice of each entity in the stacked feature vector."""
        return _slices([e.feature_size for e in self.entities])

    def image_slices(self) -> list[slice]:
        """Slice of each entity in a stacked pixel measurement (ellipse 5, point 2)."""
        return _slices([e.image_size for e in self.entities])


def _slices(sizes) -> list[slice]:
    out, i = [], 0
    for n in sizes:
        out.append(slice(i, i + n))
        i += n
    return out


def stacked_feature_expr(target: Target, centers_cam, radii) -> ca.SX | ca.MX:
    """Stacked feature vector for camera-frame centres (n, 3 rows or list) and radii (n,)."""
    return ca.vertcat(
        *[e.feature_expr(centers_cam[i], radii[i]) for i, e in enumerate(target.entities)]
    )


def _numeric(target: Target, what: str, centers_cam: np.ndarray) -> list[np.ndarray]:
    """Evaluate each entity's '<kind>_<what>' Function at its camera-frame centre; centres
    (n, 3), or (k, n, 3) for k views at once (one call per entity: (size, k) each)."""
    C = np.asarray(centers_cam, dtype=float)
    behind = [
        lab for i, (lab, e) in enumerate(zip(target.labels, target.entities))
        if np.any(C[..., i, 2] <= e.radius)
    ]
    if behind:
        raise ValueError(f"not in front of the camera: {', '.join(behind)}")
    return [
        np.array(features.function(f"{e.kind}_{what}")(C[..., i, :].T, e.radius))
        for i, e in enumerate(target.entities)
    ]


def features_from_centers(target: Target, centers_cam: np.ndarray) -> np.ndarray:
    """Stacked normalized features (m,) for camera-frame centres (n, 3); (k, m) for (k, n, 3)."""
    if np.ndim(centers_cam) == 3:
        return np.vstack(_numeric(target, "feature", centers_cam)).T
    return np.concatenate([f.reshape(-1) for f in _numeric(target, "feature", centers_cam)])


def interaction_from_centers(target: Target, centers_cam: np.ndarray) -> np.ndarray:
    """Stacked (m, 6) interaction matrix for camera-frame centres (n, 3)."""
    return np.vstack(_numeric(target, "interaction", centers_cam))


def features_at(target: Target, pose: Pose) -> np.ndarray:
    """Stacked normalized features of the target seen from a camera pose (world frame)."""
    return features_from_centers(target, camera_from_parent(pose, target.centers))


def interaction_at(target: Target, pose: Pose) -> np.ndarray:
    """Stacked (m, 6) interaction matrix of the target at a camera pose (world frame)."""
    return interaction_from_centers(target, camera_from_parent(pose, target.centers))


def check_target_rank(target: Target, pose: Pose, tol: float = 1e-6) -> int:
    """Rank of the stacked interaction matrix at a pose; ValueError if it is below 6.

    Two spheres (or a sphere and a point) are symmetric about the line through them, so at
    least three spheres, or a sphere and two points, or four points are needed (issue #2).
    """
    ns, npnt = len(target.spheres), len(target.points)
    if not (ns >= 3 or (ns >= 1 and npnt >= 2) or npnt >= 4):
        raise ValueError(
            f"target of {ns} sphere(s) and {npnt} point(s) cannot constrain 6 degrees of "
            "freedom: use >= 3 spheres, >= 1 sphere + >= 2 points, or >= 4 points"
        )
    sv = np.linalg.svd(interaction_at(target, pose), compute_uv=False)
    rank = int(np.sum(sv > tol * sv[0]))
    if rank < 6:
        raise ValueError(
            f"target constrains only {rank} of 6 degrees of freedom at this pose "
            f"(singular values {np.array2string(sv, precision=3)}): entities are degenerate "
            "(e.g. collinear)"
        )
    return rank
