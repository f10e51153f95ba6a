"""Random scenes that validate: a target, two camera poses that see it, obstacles in the way.

``generate_scenario(n_spheres, n_points, n_obstacles, seed)`` builds a scenario in the paper's
layout (world frame = F*, the desired camera at the origin looking along +z at the target): a
rotated and offset initial pose F°, spheres and points around a centroid at depth 19-24, and
obstacles (boxes and balls) across the straight path between the camera centres. Lengths are
in the scenario's unit, angles in radians in the file.

A candidate is accepted when every end-pose margin (``scenario.end_pose_margins``) exceeds its
requirement by ``SLACK`` and it passes ``scenario_from_dict``; a stage that keeps failing
raises ``ValueError`` naming its most frequent rejection. Everything is drawn from
``numpy.random.default_rng(seed)``: the same arguments give the same file, byte for byte.
Sampling ranges and rationale: docs/design.md §12.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from . import __version__
from .constraints import cone_separation_deg, image_margins_px, obstacle_distance
from .geometry import Pose, matrix_from_rotvec
from .scenario import (
    BoxObstacle, CameraSpec, Noise, PlannerConfig, Scenario, ScenarioError, SphereObstacle,
    end_pose_margins, scenario_from_dict, scenario_yaml, write_text_atomic,
)
from .target import Point, Sphere, Target

# Extra margin (beyond planner.margins) required at both end poses of a generated scene, per
# margin kind (units of docs/design.md §5): room for noise, calibration and pose perturbations.
SLACK = {"fov": 15.0, "occlusion": 1.0, "clearance": 1.0, "depth": 1.0, "visibility": 1.0}
IMAGE_SIZE = (800, 600)
# Obstacles are sized from the distance L between the camera centres (box sides <= 0.22 L, at
# >= 0.35 L from either end): from L = 20 on, both camera centres keep clearance + slack.
MIN_PATH_WITH_OBSTACLES = 20.0
K_TRUE = ((400.0, 0.0, 400.0), (0.0, 400.0, 300.0), (0.0, 0.0, 1.0))


@dataclass(frozen=True)
class _Rejection:
    """Why a candidate was rejected (the field and problem), for the final error message."""

    where: str
    problem: str


def check_counts(n_spheres: int, n_points: int, n_obstacles: int, max_tries: int = 1) -> None:
    """ValueError naming the argument when the counts cannot make a valid scene."""
    for name, v in (("n_spheres", n_spheres), ("n_points", n_points),
                    ("n_obstacles", n_obstacles)):
        if int(v) != v or v < 0:
            raise ValueError(f"{name}: must be an integer >= 0, got {v!r}")
    if not (n_spheres >= 3 or (n_spheres >= 1 and n_points >= 2) or n_points >= 4):
        raise ValueError(
            f"n_spheres, n_points: a target of {n_spheres} sphere(s) and {n_points} point(s) "
            "cannot constrain 6 degrees of freedom: use >= 3 spheres, >= 1 sphere + >= 2 "
            "points, or >= 4 points")
    if n_spheres + n_points > 12:
        raise ValueError(f"n_spheres + n_points: at most 12 entities fit in one view, got "
                         f"{n_spheres + n_points}")
    if n_obstacles > 4:
        raise ValueError(f"n_obstacles: at most 4, got {n_obstacles}")
    if int(max_tries) != max_tries or max_tries < 1:
        raise ValueError(f"max_tries: must be an integer >= 1, got {max_tries!r}")


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _r(x, nd: int = 3) -> list:
    """Rounded plain floats (the file holds exactly what was validated)."""
    return [round(float(v), nd) + 0.0 for v in np.ravel(x)]  # + 0.0: no '-0.0' in files


def _fits(C: np.ndarray, r: np.ndarray, poses: list, camera: dict, margins) -> bool:
    """Cheap pre-check of a new entity (last row of C, r) against the others, at both poses:
    no intersection, image margins with both K and angular gaps with the generator's slack
    (the formulas of vsplan.constraints; the full validation follows in _validated)."""
    c, rc = C[-1], r[-1]
    for i in range(len(C) - 1):
        if np.linalg.norm(C[i] - c) < r[i] + rc + margins.clearance:
            return False
    for R, t in poses:
        if np.linalg.norm(c - t) < rc + margins.clearance + SLACK["clearance"]:
            return False
        cam = (R.T @ (C - t).T).T
        if cam[-1, 2] - rc < margins.depth + SLACK["depth"]:
            return False
        for K in (camera["K"], camera["K_estimated"]):
            px = image_margins_px(np.array(K), *camera["image_size"], cam[-1:], rc)
            if px.min() < margins.image_px + SLACK["fov"]:
                return False
        for i in range(len(C) - 1):
            gap = float(cone_separation_deg(cam[i], r[i], cam[-1], rc))
            if gap < margins.occlusion_deg + SLACK["occlusion"]:
                return False
    return True


def _target(rng: np.random.Generator, ns: int, npnt: int, centroid: np.ndarray, poses: list,
            camera: dict, margins, tries: int) -> dict | None:
    """Entities placed one by one around the centroid (world frame = F*), each pre-checked at
    both poses; None when one of them finds no place in `tries` draws."""
    C, r = np.zeros((0, 3)), np.zeros(0)
    for k in range(ns + npnt):
        for _ in range(tries):
            z = centroid[2] + rng.uniform(-3.0, 3.0)
            c = np.array(_r(centroid + np.array([rng.uniform(-0.45, 0.45) * z,
                                                 rng.uniform(-0.33, 0.33) * z, z - centroid[2]])))
            rc = round(float(rng.uniform(1.2, 2.2)), 3) if k < ns else 0.0
            if _fits(np.vstack([C, c]), np.append(r, rc), poses, camera, margins):
                C, r = np.vstack([C, c]), np.append(r, rc)
                break
        else:
            return None
    return {"spheres": [{"center": _r(C[i]), "radius": float(r[i])} for i in range(ns)],
            "points": [_r(C[i]) for i in range(ns, ns + npnt)]}


ROTATION_DEG = (20.0, 70.0)  # default range of the initial pose's rotation


def _initial_pose(rng: np.random.Generator, centroid: np.ndarray,
                  rotation_deg: tuple = ROTATION_DEG) -> dict:
    """A random rotation in rotation_deg (deg), the camera on its optical axis through the
    centroid (near 180 deg about an axis across the view it looks back from behind)."""
    angle = np.radians(rng.uniform(*rotation_deg))
    rotvec = np.array(_r(angle * _unit(rng), 6))
    R = matrix_from_rotvec(rotvec)
    distance = np.linalg.norm(centroid) * rng.uniform(0.8, 1.25)
    offset = R @ np.array([rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), 0.0])
    t = centroid - distance * R[:, 2] + offset
    return {"rotvec": list(rotvec), "t": _r(t)}


def _obstacle(rng: np.random.Generator, k: int, a: np.ndarray, b: np.ndarray) -> dict:
    """A box (k even) or a ball (k odd) centred near the segment a-b, which it intersects."""
    length = float(np.linalg.norm(b - a))
    d = (b - a) / length
    side = np.cross(d, _unit(rng))
    side /= np.linalg.norm(side)
    if k % 2 == 0:
        size = length * rng.uniform(0.12, 0.22, size=3)
        reach = 0.3 * float(np.min(size))  # < half the smallest side: the segment goes through
        rotvec = np.radians(rng.uniform(-30.0, 30.0, size=3))
    else:
        radius = length * rng.uniform(0.07, 0.12)
        reach = 0.5 * radius
    center = a + rng.uniform(0.35, 0.65) * (b - a) + rng.uniform(0.0, reach) * side
    if k % 2 == 0:
        return {"box": {"center": _r(center), "size": _r(size), "rotvec": _r(rotvec, 6)}}
    return {"sphere": {"center": _r(center), "radius": round(float(radius), 3)}}


def _camera(rng: np.random.Generator, calibration_pct: float, noise_std_px: float) -> dict:
    K = np.array(K_TRUE)
    err = 1.0 + 0.01 * calibration_pct * rng.uniform(-1.0, 1.0, size=4)
    K_est = K.copy()
    K_est[0, 0], K_est[1, 1], K_est[0, 2], K_est[1, 2] = K[0, 0] * err[0], K[1, 1] * err[1], \
        K[0, 2] * err[2], K[1, 2] * err[3]
    return {"image_size": list(IMAGE_SIZE), "K": [_r(row, 2) for row in K],
            "K_estimated": [_r(row, 2) for row in K_est],
            "noise": {"std_px": float(noise_std_px), "clip_px": 2.0 * float(noise_std_px) or 1.0}}


def _obstacle_object(ob: dict) -> BoxObstacle | SphereObstacle:
    if "box" in ob:
        b = ob["box"]
        return BoxObstacle(np.array(b["center"], float), np.array(b["size"], float),
                           matrix_from_rotvec(b["rotvec"]))
    return SphereObstacle(np.array(ob["sphere"]["center"], float), float(ob["sphere"]["radius"]))


def _unchecked(data: dict) -> Scenario:
    """The Scenario of generator data without validation (for the cheap slack test only)."""
    cam, poses, tgt = data["camera"], data["poses"], data["target"]
    return Scenario(
        name=data["name"],
        camera=CameraSpec(np.array(cam["K"], float), np.array(cam["K_estimated"], float),
                          int(cam["image_size"][0]), int(cam["image_size"][1]),
                          Noise(**cam["noise"])),
        initial=Pose.from_rotvec(poses["initial"]["rotvec"], poses["initial"]["t"]),
        desired=Pose.from_rotvec(poses["desired"]["rotvec"], poses["desired"]["t"]),
        target=Target([Sphere(e["center"], e["radius"]) for e in tgt["spheres"]],
                      [Point(p) for p in tgt["points"]]),
        obstacles=tuple(_obstacle_object(ob) for ob in data["obstacles"]),
    )


def _short_margin(s: Scenario) -> _Rejection | None:
    """The first end-pose margin below its requirement plus the generator's slack, or None."""
    for m in end_pose_margins(s):
        need = m.required + SLACK.get(m.kind, 0.0)
        if not m.value >= need:
            return _Rejection(m.path, f"{m.kind} margin {m.value:.3g} {m.unit} at the {m.pose} "
                              f"pose, the generator wants >= {need:.3g}")
    return None


def _validated(data: dict) -> Scenario | _Rejection:
    """The scenario if it passes the generator's slack and then full validation, else why not."""
    short = _short_margin(_unchecked(data))
    if short is not None:
        return short
    try:
        return scenario_from_dict(data)
    except ScenarioError as exc:
        return _Rejection(exc.path, exc.problem)


def _clear(ob, s: Scenario, need: float) -> _Rejection | None:
    """Pre-check: both camera centres `need` and every entity 2 need from the obstacle."""
    for which in ("initial", "desired"):
        d = obstacle_distance(getattr(s, which).t, ob)
        if d < need:
            return _Rejection(f"poses.{which}.t", f"{d:.3g} from the new obstacle, the "
                              f"generator wants >= {need:.3g}")
    for label, c, r in zip(s.target.labels, s.target.centers, s.target.radii):
        d = obstacle_distance(c, ob) - r
        if d < 2 * need:
            return _Rejection(label, f"{d:.3g} from the new obstacle, the generator wants "
                              f">= {2 * need:.3g}")
    return None


def _straight_path_clearance(s: Scenario, obstacle) -> float:
    """Smallest distance from the straight segment between the camera centres to an obstacle."""
    a, b = s.initial.t, s.desired.t
    return min(obstacle_distance(a + w * (b - a), obstacle) for w in np.linspace(0.0, 1.0, 41))


def _fail(stage: str, tries: int, rejections: list[_Rejection], hint: str) -> ValueError:
    common = Counter(f"{r.where}: {r.problem}" for r in rejections).most_common(1)
    last = common[0][0] if common else "no candidate"
    return ValueError(f"could not generate {stage} in {tries} tries (most frequent rejection: "
                      f"{last}); {hint}")


def _generate(n_spheres: int, n_points: int, n_obstacles: int, seed: int,
              calibration_pct: float, noise_std_px: float, max_tries: int,
              rotation_deg: tuple = ROTATION_DEG) -> tuple[dict, Scenario]:
    check_counts(n_spheres, n_points, n_obstacles, max_tries)
    lo, hi = (float(v) for v in rotation_deg)
    if not 0 <= lo <= hi <= 180:
        raise ValueError(f"rotation_deg: must be 0 <= LO <= HI <= 180, got {lo:g} {hi:g}")
    if not 0 <= calibration_pct < 50:
        raise ValueError(f"calibration_pct: must be in [0, 50), got {calibration_pct!r}")
    if not noise_std_px >= 0:
        raise ValueError(f"noise_std_px: must be >= 0, got {noise_std_px!r}")
    rng = np.random.default_rng(int(seed))
    base = {
        "name": f"generated-{n_spheres}s-{n_points}p-{n_obstacles}o-seed{int(seed)}",
        "description": (f"vsplan generate --spheres {n_spheres} --points {n_points} --obstacles "
                        f"{n_obstacles} --seed {int(seed)}: random target and initial pose; "
                        "obstacles across the straight path between the camera centres."),
        "units": "mm",
        "seed": int(seed),
        "camera": _camera(rng, calibration_pct, noise_std_px),
        # planner / estimation / control are left out: the file takes the current defaults.
    }
    margins = PlannerConfig().margins
    desired = {"rotvec": [0.0, 0.0, 0.0], "t": [0.0, 0.0, 0.0]}
    rejections: list[_Rejection] = []
    # Stage 1: target and the two poses, no obstacle.
    for _ in range(max_tries):
        depth = rng.uniform(19.0, 24.0)
        centroid = np.array([rng.uniform(-2.0, 2.0), rng.uniform(-1.5, 1.5), depth])
        initial = _initial_pose(rng, centroid, (lo, hi))
        if n_obstacles and np.linalg.norm(initial["t"]) < MIN_PATH_WITH_OBSTACLES:
            rejections.append(_Rejection("poses.initial.t", "too close to the desired camera "
                                         "for an obstacle to fit between them"))
            continue
        poses = [(matrix_from_rotvec(p["rotvec"]), np.array(p["t"])) for p in (initial, desired)]
        target = _target(rng, n_spheres, n_points, centroid, poses, base["camera"], margins, 30)
        if target is None:
            rejections.append(_Rejection("target", "an entity found no place visible and "
                                         "apart from the others at both poses"))
            continue
        data = {**base, "target": target, "obstacles": [],
                "poses": {"initial": initial, "desired": desired}}
        scene = _validated(data)
        if isinstance(scene, Scenario):
            break
        rejections.append(scene)
    else:
        near = sum(r.where == "poses.initial.t" for r in rejections)
        raise _fail(f"a target of {n_spheres} sphere(s) and {n_points} point(s) visible from "
                    "both poses", max_tries, rejections,
                    "ask for a larger rotation (--rotation-deg) or no obstacles"
                    if 2 * near > len(rejections) else "ask for fewer entities")
    # Stage 2: obstacles one at a time, each across the straight path, both ends still valid.
    for k in range(n_obstacles):
        rejections = []
        for _ in range(max_tries):
            ob = _obstacle(rng, k, scene.initial.t, scene.desired.t)
            obj = _obstacle_object(ob)
            why = _clear(obj, scene, margins.clearance + SLACK["clearance"])
            if why is None and _straight_path_clearance(scene, obj) >= margins.clearance:
                why = _Rejection(f"obstacles[{k}]", "misses the straight path")
            if why is None:
                cand = {**data, "obstacles": [*data["obstacles"], ob]}
                got = _validated(cand)
                if isinstance(got, Scenario):
                    data, scene = cand, got
                    break
                why = got
            rejections.append(why)
        else:
            raise _fail(f"obstacles[{k}] across the straight path with both end poses clear",
                        max_tries, rejections, "ask for fewer obstacles")
    return data, scene


def generate_data(n_spheres: int, n_points: int, n_obstacles: int, seed: int, *,
                  calibration_pct: float = 2.0, noise_std_px: float = 0.5,
                  max_tries: int = 200, rotation_deg: tuple = ROTATION_DEG) -> dict:
    """Plain scenario data (as in a YAML file) of a random valid scene; see generate_scenario."""
    return _generate(n_spheres, n_points, n_obstacles, seed, calibration_pct, noise_std_px,
                     max_tries, rotation_deg)[0]


def generate_scenario(n_spheres: int, n_points: int, n_obstacles: int, seed: int, *,
                      calibration_pct: float = 2.0, noise_std_px: float = 0.5,
                      max_tries: int = 200, rotation_deg: tuple = ROTATION_DEG) -> Scenario:
    """A random valid Scenario (world frame = F*, lengths in mm), reproducible from seed.

    calibration_pct: K_estimated differs from the true K by up to this much per intrinsic (%);
    noise_std_px: image noise std (px, clipped at twice that); rotation_deg: (lo, hi) range of
    the initial pose's rotation from the desired one (deg, within [0, 180]). ValueError for impossible
    counts or when max_tries candidates in a row are rejected.
    """
    return _generate(n_spheres, n_points, n_obstacles, seed, calibration_pct, noise_std_px,
                     max_tries, rotation_deg)[1]


def generated_yaml(data: dict, comments: bool = True) -> str:
    """YAML text of generator data (what `vsplan generate` writes); load_scenario reads it."""
    header = (f"vsplan {__version__}: {data['description'].split(':')[0]}\n"
              "Random but reproducible: the same command writes the same file.")
    return scenario_yaml(data, comments=comments, header=header)


def write_generated(data: dict, path, comments: bool = True) -> None:
    """Write generator data as a scenario file, atomically."""
    write_text_atomic(path, generated_yaml(data, comments))
