"""Photo-like camera images of a scenario's target, for tests and demos (`vsplan render`).

Each sphere is ray cast through ``supersample``^2 sub-pixel centres of its bounding box
(docs/design.md §3 pixel convention, true K): a sub-pixel whose ray meets the ball takes the
sphere's colour times a Lambertian shade, ambient + (1 - ambient) max(0, n.l), with n the
surface normal and l the light direction (camera frame). Points are flat discs of ``size_px``
diameter. Sub-pixels are averaged into pixels (anti-aliasing) and entities composited far to
near over a grey textured background (smooth value noise); then optional Gaussian blur, sensor
noise (grey levels of 255) and 8-bit quantisation. ``jitter`` moves each entity's image by a
clipped Gaussian pixel offset (the scenario's camera noise), drawn in entity order.

The output is an (H, W, 3) uint8 array; ``write_png`` stores it atomically. Only used for
making images: the estimator never sees this module (detection: vsplan.detect).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import features
from .geometry import Pose, camera_from_parent
from .imaging import clipped_normal, pixel_ellipse_from_normalized
from .scenario import write_bytes_atomic

DEFAULT_COLOR = (0.85, 0.35, 0.1)  # entities without a colour (RGB in [0, 1])
DEFAULT_MARKER_PX = 8.0


@dataclass(frozen=True)
class RenderOptions:
    """Rendering settings: anti-aliasing, light, background, blur and sensor noise."""

    supersample: int = 4  # sub-pixels per pixel side
    blur_px: float = 0.0  # Gaussian blur sigma (px)
    noise_grey: float = 2.0  # sensor noise std (grey levels of 255)
    ambient: float = 0.35  # shade of the unlit side
    light: tuple = (-0.4, -0.5, -1.0)  # direction towards the light, camera frame
    background: tuple = (0.35, 0.6)  # grey range of the textured background
    texture_px: float = 40.0  # size of the background's texture blobs (px)


def _ray_grid(K, lo, hi, s, offset):
    """Normalized ray directions (x, y) through the sub-pixel centres of pixels [lo, hi)."""
    u = lo[0] + (np.arange((hi[0] - lo[0]) * s) + 0.5) / s - offset[0]
    v = lo[1] + (np.arange((hi[1] - lo[1]) * s) + 0.5) / s - offset[1]
    Kinv = np.linalg.inv(K)
    U, V = np.meshgrid(u, v)
    x = Kinv[0, 0] * U + Kinv[0, 1] * V + Kinv[0, 2]
    y = Kinv[1, 1] * V + Kinv[1, 2]
    return x, y


def _bbox(center, half, width, height, pad=2.0):
    lo = np.maximum(np.floor(center - half - pad), 0).astype(int)
    hi = np.minimum(np.ceil(center + half + pad), [width, height]).astype(int)
    return lo, hi


def _sphere_layer(K, width, height, c, r, rgb, opt, offset):
    """(lo, hi, alpha (h, w), premultiplied colour (h, w, 3)) of one sphere, or None."""
    ell = np.array(features.function("sphere_ellipse")(c, r)).reshape(-1)
    center, N = pixel_ellipse_from_normalized(K, ell)
    lo, hi = _bbox(center + offset, np.sqrt(np.diag(4.0 * N)), width, height)
    if np.any(hi <= lo):
        return None
    s = int(opt.supersample)
    light = np.asarray(opt.light, float) / np.linalg.norm(opt.light)

    def strip(lo, hi):
        x, y = _ray_grid(K, lo, hi, s, offset)
        # Ray t (x, y, 1) meets |P - c| = r: a t^2 - 2 b t + cc = 0 (near root).
        a = x * x + y * y + 1.0
        b = x * c[0] + y * c[1] + c[2]
        cc = c @ c - r * r
        disc = b * b - a * cc
        hit = disc >= 0
        t = (b - np.sqrt(np.maximum(disc, 0.0))) / a
        n = (np.stack([t * x, t * y, t], -1) - c) / r
        shade = opt.ambient + (1.0 - opt.ambient) * np.clip(n @ light, 0.0, None)
        return _pool(lo, hi, s, hit, shade[..., None] * np.asarray(rgb, float))
    return _in_strips(lo, hi, s, strip)


def _disc_layer(K, width, height, P, size_px, rgb, opt, offset):
    """The layer of a point's flat disc marker of diameter size_px, or None."""
    uv = (K @ (P / P[2]))[:2] + offset
    rad = 0.5 * size_px
    lo, hi = _bbox(uv, np.array([rad, rad]), width, height)
    if np.any(hi <= lo):
        return None
    s = int(opt.supersample)

    def strip(lo, hi):
        u = lo[0] + (np.arange((hi[0] - lo[0]) * s) + 0.5) / s
        v = lo[1] + (np.arange((hi[1] - lo[1]) * s) + 0.5) / s
        U, V = np.meshgrid(u, v)
        hit = (U - uv[0]) ** 2 + (V - uv[1]) ** 2 <= rad * rad
        return _pool(lo, hi, s, hit, np.broadcast_to(np.asarray(rgb, float), hit.shape + (3,)))
    return _in_strips(lo, hi, s, strip)


STRIP_RAYS = 2**20  # sub-pixel rays cast at once (~100 MB of temporaries), whatever the image


def _in_strips(lo, hi, s, strip):
    """strip(lo, hi) over bands of pixel rows of the box [lo, hi), stacked: bounded memory."""
    rows = max(1, STRIP_RAYS // ((hi[0] - lo[0]) * s * s))
    parts = [strip(np.array([lo[0], y]), np.array([hi[0], min(y + rows, hi[1])]))
             for y in range(lo[1], hi[1], rows)]
    return (lo, hi, np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts]))


def _pool(lo, hi, s, hit, colour):
    h, w = hit.shape[0] // s, hit.shape[1] // s
    alpha = hit.reshape(h, s, w, s).mean(axis=(1, 3))
    pre = (colour * hit[..., None]).reshape(h, s, w, s, 3).mean(axis=(1, 3))
    return lo, hi, alpha, pre


def background(width: int, height: int, rng: np.random.Generator, opt: RenderOptions) -> np.ndarray:
    """(H, W) grey textured background: bicubic-smoothed random values in opt.background."""
    from scipy import ndimage

    gh = max(2, int(np.ceil(height / opt.texture_px)) + 1)
    gw = max(2, int(np.ceil(width / opt.texture_px)) + 1)
    coarse = rng.uniform(*opt.background, (gh, gw))
    fine = ndimage.zoom(coarse, (height / gh, width / gw), order=3, mode="nearest")
    fine = fine[:height, :width]
    if fine.shape != (height, width):
        fine = np.pad(fine, ((0, height - fine.shape[0]), (0, width - fine.shape[1])), mode="edge")
    return np.clip(fine, 0.0, 1.0)


def render_view(target, K, width: int, height: int, pose: Pose, rng: np.random.Generator,
                options: RenderOptions = RenderOptions(), jitter=None) -> np.ndarray:
    """(H, W, 3) uint8 image of a target (vsplan.target.Target) seen from a world pose.

    K: true intrinsics; rng draws the background, the jitter offsets (entity order; jitter:
    a scenario Noise, or an (n, 2) array of the offsets in px, or None) and the sensor noise,
    in that order. Entities without a colour
    are drawn in DEFAULT_COLOR; points without size_px as DEFAULT_MARKER_PX discs.
    """
    from scipy import ndimage

    K = np.asarray(K, dtype=float)
    img = np.repeat(background(width, height, rng, options)[..., None], 3, axis=-1)
    C = camera_from_parent(pose, target.centers)
    layers = []
    given = jitter if isinstance(jitter, np.ndarray) else None
    for k, (e, c) in enumerate(zip(target.entities, C)):
        if given is not None:
            offset = np.asarray(given[k], dtype=float)
        elif jitter is not None and jitter.std_px > 0:
            offset = clipped_normal(rng, jitter, 2)
        else:
            offset = np.zeros(2)
        if c[2] <= e.radius:
            continue  # behind the camera: not in the picture
        rgb = getattr(e, "color", None) or DEFAULT_COLOR
        if e.kind == "sphere":
            layer = _sphere_layer(K, width, height, c, e.radius, rgb, options, offset)
        else:
            size = getattr(e, "size_px", None) or DEFAULT_MARKER_PX
            layer = _disc_layer(K, width, height, c, size, rgb, options, offset)
        if layer is not None:
            layers.append((float(np.linalg.norm(c)) - e.radius, layer))
    for _, (lo, hi, alpha, pre) in sorted(layers, key=lambda x: -x[0]):  # far to near
        view = img[lo[1]:hi[1], lo[0]:hi[0]]
        view *= 1.0 - alpha[..., None]
        view += pre
    if options.blur_px > 0:
        img = ndimage.gaussian_filter(img, (options.blur_px, options.blur_px, 0))
    if options.noise_grey > 0:
        img = img + rng.normal(0.0, options.noise_grey / 255.0, img.shape)
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)


def render_pair(scenario, out_dir, seed: int, options: RenderOptions = RenderOptions(),
                jitter: bool = True) -> tuple[Path, Path]:
    """Write OUT/initial.png and OUT/desired.png of a scenario with true poses; their paths.

    One stream default_rng([seed, 14]) draws the initial view, then the desired one; jitter
    applies the scenario's camera noise to each entity's image position.
    """
    rng = np.random.default_rng([int(seed), 14])
    cam = scenario.camera
    paths = []
    for which in ("initial", "desired"):
        img = render_view(scenario.target, cam.K, cam.width, cam.height, getattr(scenario, which),
                          rng, options, cam.noise if jitter else None)
        paths.append(Path(out_dir) / f"{which}.png")
        write_png(paths[-1], img)
    return paths[0], paths[1]


def write_png(path, image: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image as PNG atomically (scenario.write_bytes_atomic)."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(image, dtype=np.uint8), "RGB").save(buf, format="PNG")
    write_bytes_atomic(path, buf.getvalue())
