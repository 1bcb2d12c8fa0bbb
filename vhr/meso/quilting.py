"""Image quilting of overlapping patches (Efros & Freeman 2001), as the seed stitches its
super-resolved 256x256 patches into the 4K displacement (4.5).

Patches sit on a regular grid with overlaps (:func:`grid_origins`). They are placed in
raster order; for each new patch the squared difference to what is already on the canvas
is computed in its left overlap and its top overlap, and the minimum-error boundary cut
through each overlap is found by dynamic programming (:func:`min_vertical_seam`,
:func:`min_horizontal_seam`: 8-connected paths, one pixel per row, resp. column). The new
patch replaces the canvas on its side of both cuts (to the right of the vertical cut and
below the horizontal one; the cut pixels themselves take the new patch).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import check


def grid_origins(size: int, patch: int, overlap: int) -> np.ndarray:
    """Patch origins 0, s, 2s, ... (stride s = patch - overlap) covering ``size``; the last one
    is moved to ``size - patch`` so the grid ends at the border (its overlap is then larger)."""
    check(patch >= 1, "grid_origins()", "patch", ">= 1", patch)
    check(0 <= overlap < patch, "grid_origins()", "overlap", f"in [0, {patch})", overlap)
    check(size >= patch, "grid_origins()", "size", f">= patch ({patch})", size)
    stride = patch - overlap
    o = list(range(0, size - patch + 1, stride))
    if o[-1] != size - patch:
        o.append(size - patch)
    return np.asarray(o, dtype=np.int64)


def _seams_batch(e: np.ndarray) -> np.ndarray:
    """Vertical minimum-cost seams of a (B, h, w) batch of error surfaces: (B, h) columns."""
    B, h, w = e.shape
    cost = np.full((h, B, w + 2), np.inf)
    cost[0, :, 1:-1] = e[:, 0]
    et = np.ascontiguousarray(np.moveaxis(e, 1, 0))
    for i in range(1, h):
        c = cost[i - 1]
        cost[i, :, 1:-1] = et[i] + np.minimum(np.minimum(c[:, :-2], c[:, 1:-1]), c[:, 2:])
    seam = np.empty((B, h), dtype=np.int64)
    b = np.arange(B)
    cur = np.argmin(cost[-1, :, 1:-1], axis=1)  # first minimum: the smaller column on ties
    seam[:, -1] = cur
    for i in range(h - 1, 0, -1):
        c = cost[i - 1]
        # padded column of cur is cur + 1; candidates cur-1, cur, cur+1 -> padded cur, cur+1, cur+2
        cand = np.stack([c[b, cur], c[b, cur + 1], c[b, cur + 2]], axis=1)
        cur = cur + np.argmin(cand, axis=1) - 1
        seam[:, i - 1] = cur
    return seam


def min_vertical_seam(err: np.ndarray) -> np.ndarray:
    """Minimum-cost top-to-bottom path through an (h, w) error surface (dynamic programming).

    C[0] = E[0], C[i, j] = E[i, j] + min(C[i-1, j-1], C[i-1, j], C[i-1, j+1]), then back-
    tracking from the smallest C[h-1]. Returns (h,) column indices; consecutive entries
    differ by at most 1. Ties go to the smaller column.
    """
    e = np.asarray(err, dtype=np.float64)
    check(e.ndim == 2 and e.shape[0] >= 1 and e.shape[1] >= 1, "min_vertical_seam()", "err",
          "an (h, w) array", e.shape)
    return _seams_batch(e[None])[0]


def min_horizontal_seam(err: np.ndarray) -> np.ndarray:
    """Minimum-cost left-to-right path through an (h, w) error surface: (w,) row indices."""
    return min_vertical_seam(np.asarray(err).T)


@dataclass(frozen=True, eq=False)
class Quilt:
    """Result of :func:`quilt`.

    Attributes
    ----------
    image: (H, W) float32 stitched image.
    seams_v: dict (i, j) -> (P,) columns (patch-local) of the vertical cut of patch (i, j), j >= 1.
    seams_h: dict (i, j) -> (P,) rows (patch-local) of the horizontal cut of patch (i, j), i >= 1.
    error: total squared error along all cuts.
    """

    image: np.ndarray
    seams_v: dict
    seams_h: dict
    error: float


def _waves(ny: int, nx: int, xs: np.ndarray, P: int) -> list[list[tuple[int, int]]]:
    """Groups of patches that can be cut at once: patch (i, j) reads the canvas written by
    (i, j-1), (i-1, j-1), (i-1, j), (i-1, j+1), so patches with equal 2i + j are independent
    when no two of them overlap, i.e. when x[j+2] - x[j] >= P; otherwise raster order."""
    if nx >= 3 and int(np.min(xs[2:] - xs[:-2])) < P:
        return [[(i, j)] for i in range(ny) for j in range(nx)]
    waves: dict[int, list] = {}
    for i in range(ny):
        for j in range(nx):
            waves.setdefault(2 * i + j, []).append((i, j))
    return [waves[k] for k in sorted(waves)]


def quilt(patches: np.ndarray, ys: np.ndarray, xs: np.ndarray, out_shape: tuple[int, int]) -> Quilt:
    """Stitch (ny, nx, P, P) patches with top-left corners (ys[i], xs[j]) by minimum-error cuts.

    Every patch overlaps its left and upper neighbours (``xs``, ``ys`` increasing from 0
    with steps in [1, P], the last patch ending at the border). The error of a cut is the
    squared difference between the new patch and the canvas as quilted so far (Efros &
    Freeman); independent patches are cut in batches (same result as raster order).
    """
    p = np.asarray(patches, dtype=np.float32)
    check(p.ndim == 4 and p.shape[2] == p.shape[3], "quilt()", "patches", "(ny, nx, P, P)", p.shape)
    ny, nx, P, _ = p.shape
    ys = np.asarray(ys, dtype=np.int64)
    xs = np.asarray(xs, dtype=np.int64)
    H, W = int(out_shape[0]), int(out_shape[1])
    check(ys.shape == (ny,) and xs.shape == (nx,), "quilt()", "ys, xs", f"of lengths ({ny}, {nx})",
          (ys.shape, xs.shape))
    for name, o, n in (("ys", ys, H), ("xs", xs, W)):
        d = np.diff(o)
        check(o[0] == 0 and o[-1] + P == n and bool(((d >= 1) & (d <= P)).all()), "quilt()", name,
              f"increasing origins from 0 to {n - P} with steps in [1, {P}]", o.tolist())
    out = np.zeros((H, W), dtype=np.float32)
    seams_v: dict = {}
    seams_h: dict = {}
    total = 0.0
    rows = np.arange(P)[:, None]
    cols = np.arange(P)[None, :]
    ow = {j: int(xs[j - 1]) + P - int(xs[j]) for j in range(1, nx)}
    oh = {i: int(ys[i - 1]) + P - int(ys[i]) for i in range(1, ny)}
    for wave in _waves(ny, nx, xs, P):
        # vertical cuts (left overlaps), batched by overlap width
        groups: dict[int, list] = {}
        for (i, j) in wave:
            if j > 0:
                groups.setdefault(ow[j], []).append((i, j))
        for w, members in groups.items():
            e = np.stack([(p[i, j][:, :w].astype(np.float64)
                           - out[ys[i]:ys[i] + P, xs[j]:xs[j] + w]) ** 2 for i, j in members])
            s = _seams_batch(e)
            for k, key in enumerate(members):
                seams_v[key] = s[k]
                total += float(e[k, np.arange(P), s[k]].sum())
        groups = {}
        for (i, j) in wave:
            if i > 0:
                groups.setdefault(oh[i], []).append((i, j))
        for h, members in groups.items():
            e = np.stack([((p[i, j][:h, :].astype(np.float64)
                            - out[ys[i]:ys[i] + h, xs[j]:xs[j] + P]) ** 2).T for i, j in members])
            s = _seams_batch(e)
            for k, key in enumerate(members):
                seams_h[key] = s[k]
                total += float(e[k, np.arange(P), s[k]].sum())
        for (i, j) in wave:
            mask = np.ones((P, P), dtype=bool)
            if (i, j) in seams_v:
                mask &= ~((cols < seams_v[(i, j)][:, None]) & (cols < ow[j]))
            if (i, j) in seams_h:
                mask &= ~((rows < seams_h[(i, j)][None, :]) & (rows < oh[i]))
            view = out[ys[i]:ys[i] + P, xs[j]:xs[j] + P]
            view[mask] = p[i, j][mask]
    return Quilt(image=out, seams_v=seams_v, seams_h=seams_h, error=total)


def cut_patches(img: np.ndarray, patch: int, overlap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut an (H, W) image into its (ny, nx, P, P) grid patches; returns (patches, ys, xs)."""
    img = np.asarray(img)
    check(img.ndim == 2, "cut_patches()", "img", "an (H, W) image", img.shape)
    ys = grid_origins(img.shape[0], patch, overlap)
    xs = grid_origins(img.shape[1], patch, overlap)
    out = np.stack([np.stack([img[y:y + patch, x:x + patch] for x in xs]) for y in ys])
    return out, ys, xs
