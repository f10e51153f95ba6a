"""Benchmark of the images path (issue #14): detection accuracy, image-based pose, detection time.

Usage: python scripts/bench_images.py [--quick] [--seeds N]

Tables printed:
1. detection accuracy on 800x600 images, spheres 30-120 px across, against the exact conic
   (vsplan.features at the true K): vsplan's renderer (Lambertian, noise 2 grey levels, blur
   0.7 px) and the test oracle's flat ray-cast images (tests/oracles.py);
2. per scene (the paper's two and 20 generated scenes, entities coloured): detection error of
   the scene's own images and the pose error of F* in F° from images against that from the
   exact analytic features, both with the same pixel offsets on every entity's image (the
   scenario's camera noise: the same noise level, even the same draws), RMS over seeds;
3. time to detect both 800x600 images (median of 7), with the load average.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from oracles import raycast_sphere_mask  # noqa: E402
from vsplan import features, from_images, render  # noqa: E402
from vsplan.detect import Look, detect  # noqa: E402
from vsplan.estimation import estimate_from_pixels  # noqa: E402
from vsplan.generate import generate_scenario  # noqa: E402
from vsplan.geometry import Pose, pose_error, relative  # noqa: E402
from vsplan.imaging import (  # noqa: E402
    clipped_normal, features_from_pixels, measure_exact, measure_pixels,
    pixel_ellipse_from_normalized,
)  # noqa: E402
from vsplan.scenario import load_scenario  # noqa: E402
from vsplan.target import Point, Sphere, Target  # noqa: E402

K = np.array([[500.0, 0.0, 400.0], [0.0, 500.0, 300.0], [0.0, 0.0, 1.0]])
W, H = 800, 600
PALETTE = [(0.88, 0.12, 0.06), (0.06, 0.25, 0.88), (0.12, 0.75, 0.19), (0.88, 0.75, 0.06),
           (0.75, 0.12, 0.75), (0.06, 0.75, 0.75), (1.0, 0.5, 0.0), (0.5, 0.0, 1.0)]


def _exact_px(c, r):
    ell = np.array(features.function("sphere_ellipse")(c, r)).reshape(-1)
    centre, N = pixel_ellipse_from_normalized(K, ell)
    return centre, np.sqrt(np.linalg.eigvalsh(4.0 * N))[::-1]


def _random_spheres(rng, n=4):
    """n camera-frame balls 30-120 px across, inside the image, apart from each other."""
    out = []
    while len(out) < n:
        z, d = rng.uniform(15, 40), rng.uniform(30, 120)
        r = d / 2 * z / K[0, 0] * 0.98
        u, v = rng.uniform(d, W - d), rng.uniform(d, H - d)
        c = np.array([(u - 400) * z / 500, (v - 300) * z / 500, z])
        centre, axes = _exact_px(c, r)
        if any(np.linalg.norm(centre - c2) < axes[0] + a2[0] + 6 for c2, a2, _ in out):
            continue
        if axes[0] > 60 or 2 * axes[1] < 30:
            continue
        out.append((centre, axes, (c, r)))
    return out


def accuracy_table(images: int) -> None:
    rng = np.random.default_rng(14)
    rows = {"vsplan render (shaded, blur 0.7, noise 2)": [], "oracle ray cast (flat, noise 2)": []}
    opt = render.RenderOptions(blur_px=0.7, noise_grey=2.0)
    for k in range(images):
        balls = _random_spheres(rng)
        cols = [PALETTE[i] for i in range(len(balls))]
        tgt = Target([Sphere(b[2][0], b[2][1], col) for b, col in zip(balls, cols)], [])
        img_v = render.render_view(tgt, K, W, H, Pose.identity(), rng, opt) / 255.0
        img_o = np.full((H, W, 3), 0.45)
        for (_, _, (c, r)), col in zip(balls, cols):
            cover = raycast_sphere_mask(K, W, H, c, r, 3).reshape(H, 3, W, 3).mean(axis=(1, 3))
            img_o += (np.asarray(col) - img_o) * cover[..., None]
        img_o = np.clip(img_o + rng.normal(0, 2 / 255, img_o.shape), 0, 1)
        looks = [Look(f"sphere[{i}]", "sphere", col) for i, col in enumerate(cols)]
        for name, img in zip(rows, (img_v, img_o)):
            for d, (centre, axes, _) in zip(detect(img, looks, name), balls):
                rows[name].append((*(d.blob.center - centre), *(np.array(d.blob.axes[:2]) - axes),
                                   2 * axes[1]))
    print(f"\n1. detection vs exact conic, {images} images 800x600, {4 * images} spheres 30-120 px")
    print(f"{'images':<44}{'centre RMS':>11}{'centre max':>11}{'axes RMS':>10}{'axes max':>10}"
          f"{'goal':>18}")
    for name, r in rows.items():
        e = np.array(r)
        cen, ax = np.hypot(e[:, 0], e[:, 1]), e[:, 2:4].ravel()
        ok = np.sqrt(np.mean(cen**2)) <= 0.1 and np.sqrt(np.mean(ax**2)) <= 0.2
        print(f"{name:<44}{np.sqrt(np.mean(cen**2)):11.4f}{cen.max():11.4f}"
              f"{np.sqrt(np.mean(ax**2)):10.4f}{np.abs(ax).max():10.4f}"
              f"{'<=0.1/<=0.2 ' + ('met' if ok else 'NOT met'):>18}")


def coloured(sc):
    """The scenario with a palette colour on every entity."""
    ents = sc.target.entities
    sph = [Sphere(e.center, e.radius, PALETTE[i]) for i, e in enumerate(sc.target.spheres)]
    ns = len(sph)
    pts = [Point(e.center, color=PALETTE[ns + j], size_px=8.0)
           for j, e in enumerate(sc.target.points)]
    assert len(ents) <= len(PALETTE)
    return dataclasses.replace(sc, target=Target(sph, pts))


def _offsets(sc, rng):
    """Clipped Gaussian pixel offsets (n, 2) of every entity's image (the scenario's noise)."""
    return clipped_normal(rng, sc.camera.noise, (len(sc.target.entities), 2))


def _shifted(px, target, off):
    """A pixel measurement with each entity's centroid moved by its offset."""
    px = np.array(px, dtype=float)
    for sl, o in zip(target.image_slices(), off):
        px[sl.start:sl.start + 2] += o
    return px


def scene_row(name, sc, seeds, tmp):
    """Detection error (no offsets) and the pose errors from images and from the exact
    analytic features, both with the same clipped-Gaussian offsets of every entity's image."""
    opt = render.RenderOptions(blur_px=0.7, noise_grey=2.0)
    sc = coloured(sc)
    cam = sc.camera
    f = np.sqrt(cam.K_estimated[0, 0] * cam.K_estimated[1, 1])
    det, pose_img, pose_ana, diff, fails = [], [], [], [], 0
    for seed in range(seeds):
        rng = np.random.default_rng([seed, 14])
        offs = {w: _offsets(sc, rng) for w in ("initial", "desired")}
        for jitter in (False, True):
            paths = []
            for w in ("initial", "desired"):
                img = render.render_view(sc.target, cam.K, cam.width, cam.height,
                                         getattr(sc, w), rng, opt,
                                         offs[w] if jitter else np.zeros_like(offs[w]))
                paths.append(Path(tmp) / f"{w}.png")
                render.write_png(paths[-1], img)
            s2 = dataclasses.replace(sc, images=tuple(str(p) for p in paths))
            try:
                views = from_images.measure_images(s2)
            except ValueError as exc:
                print(f"   {name} seed {seed}: detection failed: {exc}")
                fails += 1
                continue
            if not jitter:  # detection error alone: against the exact images (true K)
                for which, pose in (("initial", sc.initial), ("desired", sc.desired)):
                    exact = measure_exact(sc.target, cam.K, cam.K_estimated, pose)
                    err = features_from_pixels(sc.target, cam.K_estimated,
                                               views[which].pixels) - exact
                    det += [np.hypot(*err[sl][:2]) * f for sl in sc.target.feature_slices()]
                continue
            est = from_images.estimate_from_images(s2, views)
            px = {w: _shifted(measure_pixels(sc.target, cam.true, getattr(sc, w)), sc.target,
                              offs[w]) for w in ("initial", "desired")}
            ana = estimate_from_pixels(sc, px["initial"], px["desired"])
            ana_err = pose_error(relative(sc.initial, sc.desired), ana.relative)
            if not (est.converged and ana.converged):
                fails += 1
            pose_img.append((est.rotation_error_deg, est.translation_error))
            pose_ana.append(ana_err)
            diff.append(pose_error(est.relative, ana.relative))
    pi, pa, dd = (np.sqrt(np.mean(np.square(x), axis=0)) for x in (pose_img, pose_ana, diff))
    ratio = max(pi[0] / pa[0], pi[1] / pa[1])
    print(f"{name:<34}{f'{len(sc.target.spheres)} spheres + {len(sc.target.points)} points':<22}"
          f"{np.sqrt(np.mean(np.square(det))):8.3f}{np.max(det):8.3f}"
          f"{pi[0]:8.3f}{pa[0]:8.3f}{pi[1]:8.3f}{pa[1]:8.3f}{dd[0]:8.3f}{dd[1]:8.3f}{ratio:7.2f}"
          f"{'  met' if ratio <= 1.5 else '  NOT met'}{f'  ({fails} not converged)' if fails else ''}")
    return ratio


def scenes_table(seeds: int, generated: int) -> None:
    scenes = [(p.stem, load_scenario(ROOT / "scenarios" / f"{p.stem}.yaml"))
              for p in (Path("paper_three_spheres"), Path("paper_sphere_points_obstacle"))]
    kinds = [(3, 0), (1, 2), (2, 2), (4, 0), (3, 2)]
    for k in range(generated):
        ns, npnt = kinds[k % len(kinds)]
        scenes.append((f"generated {ns}s+{npnt}p seed {k}", generate_scenario(ns, npnt, 0, k)))
    print(f"\n2. per scene, {seeds} seeds: detection error (px, images without offsets, vs the "
          "exact image); RMS error of F* in F° (deg, length) from images (blur 0.7, noise 2 "
          "grey levels) and from the exact analytic features, both with the same clipped "
          "Gaussian offsets (the scenario's camera noise) on every entity's image; img-ana: RMS "
          "difference of the two estimates")
    print(f"{'scene':<34}{'target':<22}{'det RMS':>8}{'det max':>8}{'rot img':>8}{'rot ana':>8}"
          f"{'tr img':>8}{'tr ana':>8}{'d rot':>8}{'d tr':>8}{'ratio':>7}  goal <= 1.5")
    with tempfile.TemporaryDirectory() as tmp:
        ratios = [scene_row(name, sc, seeds, tmp) for name, sc in scenes]
    print(f"{'all':<56}{'':>80}{np.median(ratios):7.2f} median, worst "
          f"{np.max(ratios):.2f}; met on {sum(r <= 1.5 for r in ratios)}/{len(ratios)}")


def timing_table(repeats: int) -> None:
    sc = coloured(load_scenario(ROOT / "scenarios" / "paper_three_spheres.yaml"))
    with tempfile.TemporaryDirectory() as tmp:
        paths = render.render_pair(sc, tmp, 0, render.RenderOptions(blur_px=0.7))
        s2 = dataclasses.replace(sc, images=tuple(str(p) for p in paths))
        from_images.measure_images(s2)  # imports and caches
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            from_images.measure_images(s2)
            times.append(time.perf_counter() - t0)
    med = float(np.median(times))
    print(f"\n3. detect both 800x600 images of §4.2 (read PNG + 3 coloured spheres each): median "
          f"{med:.3f} s, min {min(times):.3f} s of {repeats} (goal <= 0.2 s: "
          f"{'met' if med <= 0.2 else 'NOT met'}); load average {os.getloadavg()[0]:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer images, seeds and scenes")
    ap.add_argument("--seeds", type=int, default=None)
    a = ap.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    accuracy_table(3 if a.quick else 10)
    scenes_table(a.seeds or (1 if a.quick else 3), 4 if a.quick else 20)
    timing_table(7)


if __name__ == "__main__":
    main()
