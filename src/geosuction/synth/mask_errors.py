"""Realistic instance-mask errors, applied to ground-truth masks before scoring (the field suite).

SAM2 and box-prompted masks are routinely a few pixels too large or too small,
slightly offset, or leak across a weak boundary onto the object next door. The
operators (numpy and OpenCV only):

=========== ====================================================================
``dilate``  grow by ``px`` (a disk of radius ``px``): every pixel within ``px`` of
            the mask joins it
``erode``   shrink by ``px``: only pixels whose whole ``px``-disk lies in the mask stay
``jitter``  shift by ``(du, dv)`` pixels (columns, rows); pixels shifted in from
            outside the image are empty
``bleed``   add the pixels of one neighbouring object within ``px`` of the mask
            (the neighbour with the most such pixels)
=========== ====================================================================

:func:`random_mask_error` draws one of :data:`MASK_ERRORS` (``"none"``
included, as a control) with equal probability, with ``px`` uniform in
1-4 (dilate, erode; jitter: a shift of that length in a uniformly drawn
direction, rounded to whole pixels) or 3-10 (bleed, so that a leak reaches a
few millimetres into the neighbour at close range).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "MASK_ERRORS",
    "bleed_mask",
    "dilate_mask",
    "erode_mask",
    "jitter_mask",
    "random_mask_error",
]

MASK_ERRORS = ("none", "dilate", "erode", "jitter", "bleed")
ERROR_PX = (1, 4)
BLEED_PX = (3, 10)


def _check_mask(mask: np.ndarray, name: str = "mask") -> np.ndarray:
    m = np.asarray(mask)
    if m.ndim != 2 or m.dtype != bool:
        raise ValueError(f"{name} must be an (H, W) bool array, got {m.dtype} {m.shape}")
    return m


def _check_px(px) -> int:
    if isinstance(px, bool) or not isinstance(px, (int, np.integer)) or px < 0:
        raise ValueError(f"px must be a non-negative integer, got {px!r}")
    return int(px)


def _disk(px: int) -> np.ndarray:
    """(2 px + 1, 2 px + 1) uint8 disk: offsets with ``du^2 + dv^2 <= px^2``."""
    d = np.arange(-px, px + 1)
    return ((d[:, None] ** 2 + d[None, :] ** 2) <= px * px).astype(np.uint8)


def dilate_mask(mask: np.ndarray, px: int) -> np.ndarray:
    """(H, W) bool: ``mask`` grown by a disk of radius ``px`` pixels."""
    import cv2

    m, px = _check_mask(mask), _check_px(px)
    if px == 0:
        return m.copy()
    return cv2.dilate(m.astype(np.uint8), _disk(px)).astype(bool)


def erode_mask(mask: np.ndarray, px: int) -> np.ndarray:
    """(H, W) bool: ``mask`` shrunk by a disk of radius ``px`` pixels (the image border counts as outside)."""
    import cv2

    m, px = _check_mask(mask), _check_px(px)
    if px == 0:
        return m.copy()
    return cv2.erode(m.astype(np.uint8), _disk(px), borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


def jitter_mask(mask: np.ndarray, shift_uv_px: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: ``mask`` moved by ``(du, dv)`` pixels: ``out[v + dv, u + du] = mask[v, u]``."""
    m = _check_mask(mask)
    du, dv = (int(x) for x in shift_uv_px)
    h, w = m.shape
    out = np.zeros_like(m)
    src = m[max(0, -dv): h - max(0, dv), max(0, -du): w - max(0, du)]
    out[max(0, dv): max(0, dv) + src.shape[0], max(0, du): max(0, du) + src.shape[1]] = src
    return out


def bleed_mask(mask: np.ndarray, neighbour: np.ndarray, px: int) -> np.ndarray:
    """(H, W) bool: ``mask`` plus the pixels of ``neighbour`` within ``px`` pixels of it."""
    m = _check_mask(mask)
    n = _check_mask(neighbour, "neighbour")
    if n.shape != m.shape:
        raise ValueError(f"neighbour must have the mask's shape {m.shape}, got {n.shape}")
    return m | (n & dilate_mask(m, px))


def _draw(kind: str, rng: np.random.Generator) -> tuple[int, tuple[int, int] | None]:
    if kind == "bleed":
        return int(rng.integers(BLEED_PX[0], BLEED_PX[1] + 1)), None
    px = int(rng.integers(ERROR_PX[0], ERROR_PX[1] + 1))
    if kind != "jitter":
        return px, None
    angle = rng.uniform(0, 2 * np.pi)
    return px, (int(round(px * np.cos(angle))), int(round(px * np.sin(angle))))


def random_mask_error(mask: np.ndarray, instance: np.ndarray, target: int, *, kinds=MASK_ERRORS,
                      rng=None) -> tuple[np.ndarray, dict]:
    """One drawn mask error applied to the ground-truth ``mask`` of object ``target``.

    Parameters
    ----------
    mask : (H, W) bool
        The target's true visible mask.
    instance : (H, W) int
        Object index per pixel (-1 for the support and background): the neighbours for ``bleed``.
    target : int
        The target's index in ``instance``.
    kinds : sequence of str
        Drawn from with equal probability (default :data:`MASK_ERRORS`).
    rng : seed or Generator

    Returns
    -------
    mask : (H, W) bool
    info : dict
        ``kind``, ``px``, ``shift_uv_px`` (jitter), ``neighbour`` (bleed; -1 when no
        neighbour was within reach, so nothing bled), ``added_px``, ``removed_px``, ``iou``.
    """
    m = _check_mask(mask)
    bad = [k for k in kinds if k not in MASK_ERRORS]
    if bad or not len(kinds):
        raise ValueError(f"kinds must be a non-empty subset of {MASK_ERRORS}, got {tuple(kinds)}")
    rng = np.random.default_rng(rng)
    kind = str(kinds[int(rng.integers(len(kinds)))])
    info: dict = {"kind": kind, "px": 0, "shift_uv_px": None, "neighbour": None}
    out = m.copy()
    if kind != "none":
        px, shift = _draw(kind, rng)
        info["px"] = px
        if kind == "dilate":
            out = dilate_mask(m, px)
        elif kind == "erode":
            out = erode_mask(m, px)
        elif kind == "jitter":
            info["shift_uv_px"] = list(shift)
            out = jitter_mask(m, shift)
        else:
            reach = dilate_mask(m, px) & ~m
            ids = np.asarray(instance)[reach]
            ids = ids[(ids >= 0) & (ids != target)]
            j = int(np.bincount(ids).argmax()) if ids.size else -1
            info["neighbour"] = j
            if j >= 0:
                out = bleed_mask(m, np.asarray(instance) == j, px)
    union = int((out | m).sum())
    info.update(added_px=int((out & ~m).sum()), removed_px=int((m & ~out).sum()),
                iou=round(float((out & m).sum()) / union, 4) if union else 1.0)
    return out, info
