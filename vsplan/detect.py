"""Detection of the target's spheres and points in a camera image (issue #14).

Each entity is segmented by colour, its largest consistent blob kept, and its outline fitted
at subpixel level:

* colour: a pixel belongs to an entity when its chroma (max - min of R, G, B) is large enough
  and its hue is near the entity's; shading scales chroma and keeps hue, so a Lambertian
  sphere is one blob from its lit side to its ambient side. Without colours every saturated
  blob is a candidate and the correspondence is solved in the fit (vsplan.correspond);
* edge field: the pixel colour projected on the entity's chroma direction is linear in the
  anti-aliased coverage (a grey background projects to 0), and dividing by the value just
  inside the blob removes the shading: the outline is the 0.5 level of that ratio, traced with
  subpixel marching squares (skimage ``find_contours``);
* sphere: an ellipse fitted to the outline (skimage ``EllipseModel``); its centre is the
  conic's centre, which is the feature's centroid (not the projected sphere centre,
  docs/math.md §1). Outline points on the image border are dropped and the sphere is reported
  ``cut``; too little arc left is an error. Point: the chroma-weighted centroid of its marker.

Pixel coordinates follow docs/design.md §3 (pixel (i, j) spans [i, i+1) x [j, j+1)). The output
is the pixel measurement of ``imaging.measure_pixels`` (sphere [u, v, N20, N11, N02], point
[u, v]), which the estimator normalizes with the believed K (docs/math.md §8). Errors are ``DetectionError``, one line
naming the entity and the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


MIN_CHROMA = 0.12  # of 1: below this a pixel is grey (background, sensor noise ~0.02)
HUE_TOL_DEG = 30.0  # a pixel's hue within this of the entity's colour belongs to it
MIN_ARC = 0.5  # a cut sphere needs outline points over at least this fraction of its angles
SECOND_BLOB = 0.25  # a second blob of this fraction of the largest's area is a conflict
MIN_AREA_PX = 4  # blobs smaller than this are noise


class DetectionError(ValueError):
    """A detection failure: one line naming the entity and the image."""


class ImageFileError(DetectionError):
    """An image file that is missing, unreadable or of the wrong size (invalid input)."""


def require_image_libraries() -> None:
    """DetectionError (one line) unless the `images` extra (scikit-image, SciPy, Pillow) is installed."""
    try:
        import PIL  # noqa: F401
        import scipy.ndimage  # noqa: F401
        import skimage.measure  # noqa: F401
    except ImportError as exc:
        raise DetectionError(f"images need the optional libraries of vsplan[images] "
                             f"(pip install 'vsplan[images]'): {exc}") from None


def _skimage():
    require_image_libraries()
    from skimage import measure

    return measure


@dataclass(frozen=True)
class Look:
    """What an entity looks like in an image: its label, kind and colour (RGB in [0, 1] or None)."""

    label: str
    kind: str  # sphere | point
    color: tuple | None = None


@dataclass(frozen=True)
class Blob:
    """One detected blob, pixel coordinates: its ellipse (spheres) and centroid (points).

    center, N: the fitted ellipse's centre (2,) and area-normalized moments (2, 2, px^2), or
    None when no ellipse could be fitted; axes: semi-axes (A >= B, px) and angle (rad);
    centroid: chroma-weighted centroid (2,); cut: the blob touches the image border;
    arc: fraction of the ellipse's angles covered by outline points.
    """

    centroid: np.ndarray
    area_px: float
    center: np.ndarray | None = None
    N: np.ndarray | None = None
    axes: tuple = ()
    cut: bool = False
    arc: float = 1.0

    def pixels(self, kind: str) -> np.ndarray:
        """The measurement of the blob as a sphere [u, v, N20, N11, N02] or a point [u, v]."""
        if kind == "sphere":
            return np.array([*self.center, self.N[0, 0], self.N[0, 1], self.N[1, 1]])
        return np.asarray(self.centroid, dtype=float)


@dataclass(frozen=True)
class Detection:
    """An entity found in an image: its Look and its Blob."""

    look: Look
    blob: Blob

    @property
    def pixels(self) -> np.ndarray:
        """Its pixel measurement: sphere [u, v, N20, N11, N02], point [u, v] (px, px^2)."""
        return self.blob.pixels(self.look.kind)

    def to_dict(self) -> dict:
        b = self.blob
        out = {"label": self.look.label, "kind": self.look.kind, "area_px": b.area_px,
               "cut": b.cut, "pixels": self.pixels.tolist()}
        if self.look.kind == "sphere":
            out.update(center_px=b.center.tolist(), axes_px=list(b.axes[:2]),
                       angle_rad=b.axes[2], arc=b.arc)
        else:
            out["center_px"] = b.centroid.tolist()
        return out


# --- colour ------------------------------------------------------------------------------------

def hue_chroma(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hue (deg, [0, 360)) and chroma (max - min) of RGB values (..., 3) in [0, 1]."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    c = np.maximum(np.maximum(r, g), b) - np.minimum(np.minimum(r, g), b)
    # The hue angle in the chromaticity plane: shading scales chroma and keeps it.
    hue = np.degrees(np.arctan2(np.sqrt(3.0) * (g - b), 2.0 * r - g - b)) % 360.0
    return hue, c


def _hue_of(rgb) -> float:
    return float(hue_chroma(np.asarray(rgb, dtype=float))[0])


def _unit(a: np.ndarray) -> np.ndarray:
    """Image values as floats in [0, 1] (8-bit arrays are scaled by 1/255)."""
    return a / 255.0 if a.dtype == np.uint8 else np.asarray(a, dtype=float)


def chroma_direction(rgb) -> np.ndarray:
    """Unit RGB direction of a colour's chroma (its part orthogonal to the grey axis)."""
    v = np.asarray(rgb, dtype=float) - np.mean(rgb)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


@dataclass(frozen=True)
class Saturated:
    """The saturated pixels of an image (chroma > MIN_CHROMA): [row, col] (k, 2) and hue (k,)."""

    shape: tuple
    pix: np.ndarray
    hue: np.ndarray

    @classmethod
    def of(cls, img: np.ndarray) -> "Saturated":
        r, g, b = img[..., 0], img[..., 1], img[..., 2]
        c = np.maximum(np.maximum(r, g), b) - np.minimum(np.minimum(r, g), b)
        pix = np.argwhere(c > (round(255 * MIN_CHROMA) if img.dtype == np.uint8 else MIN_CHROMA))
        hue = hue_chroma(_unit(img[pix[:, 0], pix[:, 1]]))[0]
        return cls(img.shape[:2], pix, hue)

    def blobs(self, rgb=None) -> list[np.ndarray]:
        """Connected blobs (8-connectivity) of the pixels of a colour's hue (or all), largest
        first, as (k, 2) [row, col] arrays."""
        from scipy import ndimage

        pix = self.pix
        if rgb is not None:
            d = np.abs((self.hue - _hue_of(rgb) + 180.0) % 360.0 - 180.0)
            pix = pix[d < HUE_TOL_DEG]
        if len(pix) == 0:
            return []
        lo = pix.min(axis=0)
        mask = np.zeros(tuple(pix.max(axis=0) - lo + 1), bool)
        mask[pix[:, 0] - lo[0], pix[:, 1] - lo[1]] = True
        lab, n = ndimage.label(mask, structure=np.ones((3, 3)))
        which = lab[pix[:, 0] - lo[0], pix[:, 1] - lo[1]]
        order = np.argsort(which, kind="stable")
        groups = np.split(pix[order], np.cumsum(np.bincount(which, minlength=n + 1))[1:-1])
        return sorted((g for g in groups if len(g) >= MIN_AREA_PX), key=len, reverse=True)


# --- one blob ------------------------------------------------------------------------------------

def _edge_ratio(img, pix, direction, pad):
    """Crop around a blob: the coverage-like ratio field and its origin [row, col]."""
    from scipy import ndimage

    H, W = img.shape[:2]
    lo = np.maximum(pix.min(axis=0) - pad, 0)
    hi = np.minimum(pix.max(axis=0) + pad + 1, [H, W])
    crop = _unit(img[lo[0]:hi[0], lo[1]:hi[1]])
    mask = np.zeros(crop.shape[:2], bool)
    mask[pix[:, 0] - lo[0], pix[:, 1] - lo[1]] = True
    f = (crop - crop.mean(axis=-1, keepdims=True)) @ direction
    inner = ndimage.binary_erosion(mask)
    if inner.sum() < 3:
        inner = mask
    # Interior level: a 3x3 mean of f over interior pixels, read at the nearest interior pixel.
    box = np.ones((3, 3))
    num = ndimage.convolve(f * inner, box, mode="constant")
    den = ndimage.convolve(inner.astype(float), box, mode="constant")
    level = np.where(inner, num / np.maximum(den, 1.0), 0.0)
    dist, (ri, ci) = ndimage.distance_transform_edt(~inner, return_indices=True)
    ratio = f / np.maximum(level[ri, ci], 1e-6)
    ratio = np.where(inner, 1.0, ratio)
    ratio = np.where(dist > pad - 0.5, 0.0, ratio)  # far from the blob: background
    return np.clip(ratio, -0.5, 1.5), lo


def measure_blob(img: np.ndarray, pix: np.ndarray, direction, fit_ellipse: bool = True) -> Blob:
    """Fit one blob (pixels (k, 2) [row, col]) of an (H, W, 3) image; pixel coordinates."""
    measure = _skimage()
    H, W = img.shape[:2]
    pad = 3
    ratio, lo = _edge_ratio(img, pix, direction, pad)
    # Centroid (points): weights clip(ratio) ~ coverage, over the blob and its band.
    rr, cc = np.mgrid[0:ratio.shape[0], 0:ratio.shape[1]]
    w = np.clip(ratio, 0.0, 1.0)
    centroid = np.array([(w * (cc + lo[1] + 0.5)).sum(), (w * (rr + lo[0] + 0.5)).sum()]) / w.sum()
    area = float(w.sum())
    cut = bool(pix[:, 0].min() == 0 or pix[:, 1].min() == 0 or pix[:, 0].max() == H - 1
               or pix[:, 1].max() == W - 1)
    if not fit_ellipse:
        return Blob(centroid, area, cut=cut)
    # Zero padding closes outlines cut by the image border; those border points are dropped.
    padded = np.pad(ratio, 1)
    contours = measure.find_contours(padded, 0.5)
    if not contours:
        return Blob(centroid, area, cut=cut)
    rc = max(contours, key=len) - 1.0 + lo  # (row, col) of pixel centres in the image
    keep = (rc[:, 0] > 0) & (rc[:, 0] < H - 1) & (rc[:, 1] > 0) & (rc[:, 1] < W - 1)
    xy = rc[keep][:, ::-1] + 0.5  # (u, v), pixel centre (i + 0.5, j + 0.5)
    model = measure.EllipseModel.from_estimate(xy) if len(xy) >= 6 else None
    if not model:
        return Blob(centroid, area, cut=cut, arc=0.0)
    center = np.asarray(model.center, dtype=float)
    a, b = (float(v) for v in model.axis_lengths)
    th = float(model.theta)
    c, s = np.cos(th), np.sin(th)
    R = np.array([[c, -s], [s, c]])
    N = R @ np.diag([a * a, b * b]) @ R.T / 4.0  # M = 4 N = A^2 u u^T + B^2 v v^T (§1)
    # Angles covered: parametric angle of each kept point, in 36 sectors.
    loc = (xy - center) @ R
    ang = np.arctan2(loc[:, 1] / max(b, 1e-9), loc[:, 0] / max(a, 1e-9))
    arc = len(np.unique(np.floor((ang + np.pi) / (2 * np.pi) * 36).astype(int) % 36)) / 36.0
    axes = (max(a, b), min(a, b), th if a >= b else th + np.pi / 2)
    return Blob(centroid, area, center, N, axes, cut, arc)


def _hex(rgb) -> str:
    return "#" + "".join(f"{int(round(255 * v)):02x}" for v in rgb)


def check_blob(blob: Blob, look: Look, image: str) -> None:
    """DetectionError if a sphere's blob has no usable ellipse (too little arc, cut)."""
    if look.kind != "sphere":
        return
    if blob.center is None or blob.arc < MIN_ARC:
        why = (f"cut by the image border, {100 * blob.arc:.0f} % of its outline left (needs "
               f"{100 * MIN_ARC:.0f} %)" if blob.cut else "no ellipse fits its outline")
        raise DetectionError(f"{image}: {look.label}: {why}")


def detect(img: np.ndarray, looks, image: str = "image") -> list[Detection]:
    """Detect each coloured entity (Look with a colour) in an (H, W, 3) RGB image (floats in
    [0, 1], or uint8).

    Returns one Detection per look, in order; DetectionError naming the entity and the image
    when an entity is not found, when a second blob claims its colour, or when a sphere is cut
    with too little arc left.
    """
    sat, out = Saturated.of(img), []
    for look in looks:
        name = f"{look.label} ({_hex(look.color)})"
        blobs = sat.blobs(look.color)
        if not blobs:
            raise DetectionError(f"{image}: {name}: not found (no pixel of its colour)")
        if len(blobs) > 1 and len(blobs[1]) >= SECOND_BLOB * len(blobs[0]):
            (r0, c0), (r1, c1) = blobs[0].mean(axis=0), blobs[1].mean(axis=0)
            raise DetectionError(
                f"{image}: {name}: two blobs claim its colour, {len(blobs[0])} px at "
                f"({c0:.0f}, {r0:.0f}) and {len(blobs[1])} px at ({c1:.0f}, {r1:.0f})")
        blob = measure_blob(img, blobs[0], chroma_direction(look.color), look.kind == "sphere")
        check_blob(blob, look, image)
        out.append(Detection(look, blob))
    return out


def detect_blobs(img: np.ndarray, count: int, image: str = "image") -> list[Blob]:
    """The count largest saturated blobs of an image (entities without colours), largest first.

    Each is measured both ways (ellipse and centroid); DetectionError when fewer are found.
    """
    blobs = Saturated.of(img).blobs()
    if len(blobs) < count:
        raise DetectionError(f"{image}: found {len(blobs)} coloured blob(s), the target has "
                             f"{count} entities")
    out = []
    for pix in blobs[:count]:
        mean = _unit(img[pix[:, 0], pix[:, 1]]).mean(axis=0)
        out.append(measure_blob(img, pix, chroma_direction(mean)))
    return out


# --- image files -----------------------------------------------------------------------------------

def read_image(path, size: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a PNG/JPEG file; ImageFileError naming the file.

    size: (width, height) the image must have (the scenario's camera.image_size).
    """
    from PIL import Image, UnidentifiedImageError

    from .scenario import open_input

    def wrong_size(w, h):
        return ImageFileError(f"{path}: image is {w}x{h} px, camera.image_size is "
                              f"{size[0]}x{size[1]}")

    try:
        with open_input(path) as f, Image.open(f) as im:
            if size is not None and tuple(im.size) != tuple(size):
                raise wrong_size(*im.size)  # from the header, before decoding (a huge file)
            im.load()
            arr = np.asarray(im.convert("RGB"), dtype=np.uint8)
    except FileNotFoundError:
        raise ImageFileError(f"{path}: no such image file") from None
    except ImageFileError:
        raise
    except UnidentifiedImageError:
        raise ImageFileError(f"{path}: cannot read the image: not an image file (PNG, "
                             "JPEG, ...)") from None
    except OSError as exc:
        raise ImageFileError(f"{path}: cannot read the image: {exc.strerror or exc}") from None
    except (ValueError, Image.DecompressionBombError) as exc:
        raise ImageFileError(f"{path}: cannot read the image: {exc}") from None
    if size is not None and (arr.shape[1], arr.shape[0]) != tuple(size):
        raise wrong_size(arr.shape[1], arr.shape[0])
    return arr
