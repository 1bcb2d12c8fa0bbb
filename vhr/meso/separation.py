"""Frequency split of a displacement map into medium (D_L) and high (D_H) bands (seed 4.3, 4.6).

Seed 4.6: "we apply a Gaussian filter to remove all high frequency data, obtaining the
medium frequency displacement map D_L. The high-frequency displacement map can be
calculated by subtraction D_H = D - D_L. Given the histogram of the displacement maps,
we iteratively optimize the filter size of the Gaussian filter so that D_H covers only
high frequency data. We find that the filter size of 29 at 4K resolution gives the best
results [in] most of examples. We apply a x64 scale to the high frequency values ...
For the medium frequency data ... we apply a sigmoid function so that all the values fit
well into the pixel range without clipping."

Choices made here (the seed does not state them):

* "filter size" is the kernel width k (odd, in texels); the Gaussian's standard deviation
  is ``sigma = k / 6`` (the kernel spans +-3 sigma), so the cut-off scales with the
  resolution together with k (:func:`filter_size`: ``29 * res / 4096``, odd, >= 3).
  Borders are mirrored (OpenCV ``BORDER_REFLECT_101``).
* The histogram-driven choice (:func:`choose_filter_size`): Figure 4.2 shows D_H as a
  narrow spike and D_L spread over a broad range. For each candidate size the histogram
  of |D_H| gives its width w(k) (the value holding ``coverage`` of the pixels). While k is
  too small, D_H misses part of the fine detail and w grows fast with k; once all fine
  detail is in D_H, w stops growing (a plateau); when k is too large, medium-frequency
  structure leaks into D_H and w grows again. The chosen size is the one where the
  histogram width changes least, i.e. the (first local) minimum of the log-log slope
  d log w / d log k.
* Encoding (:class:`Encoding`): ``e_H = 64 D_H`` (D_H in mm; a power of two, so decoding
  is exact) and ``e_L = sigmoid(D_L / low_scale_mm)`` with ``low_scale_mm = 1.0`` by
  default: +-4.6 mm map into [0.01, 0.99]. Both are invertible; the round trip is exact
  for D_H and within float32 round-off (times the logit's conditioning) for D_L.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import check

SIZE_AT_4K = 29
HIGH_GAIN = 64.0


def _odd_at_least_3(x: float) -> int:
    k = 2 * int(np.floor((x - 1.0) / 2.0 + 0.5)) + 1  # nearest odd, halves up
    return max(3, k)


def filter_size(res: int, size_at_4k: int = SIZE_AT_4K) -> int:
    """Gaussian kernel width for a map of ``res`` texels: ``size_at_4k * res / 4096``, odd, >= 3 (4.6).

    ``filter_size(4096) == 29``, ``filter_size(1024) == 7``, ``filter_size(256) == 3``.
    """
    check(int(res) >= 1, "filter_size()", "res", ">= 1", res)
    check(int(size_at_4k) >= 1, "filter_size()", "size_at_4k", ">= 1", size_at_4k)
    return _odd_at_least_3(size_at_4k * int(res) / 4096.0)


def gaussian(d: np.ndarray, size: int) -> np.ndarray:
    """Gaussian blur of an (H, W) map with an odd kernel width ``size`` and sigma = size / 6."""
    import cv2

    d = np.asarray(d)
    check(d.ndim == 2, "gaussian()", "d", "an (H, W) map", d.shape)
    check(int(size) >= 1 and int(size) % 2 == 1, "gaussian()", "size", "an odd integer >= 1", size)
    dt = np.float64 if d.dtype == np.float64 else np.float32
    return cv2.GaussianBlur(d.astype(dt, copy=False), (int(size), int(size)), sigmaX=size / 6.0,
                            sigmaY=size / 6.0, borderType=cv2.BORDER_REFLECT_101)


@dataclass(frozen=True, eq=False)
class Bands:
    """A displacement map split into bands (4.3).

    Attributes
    ----------
    low: (H, W) float32 medium-frequency displacement D_L in mm (the Gaussian of D).
    high: (H, W) float32 high-frequency displacement D_H = D - D_L in mm.
    size: the Gaussian kernel width used, in texels.
    """

    low: np.ndarray
    high: np.ndarray
    size: int

    @property
    def total(self) -> np.ndarray:
        """(H, W) D = D_L + D_H in mm."""
        return self.low + self.high


def split(d: np.ndarray, size: int | None = None) -> Bands:
    """Split an (H, W) displacement map (mm) into D_L = Gaussian(D) and D_H = D - D_L (4.3, 4.6).

    ``size`` defaults to :func:`filter_size` of ``max(H, W)`` (29 at 4K).
    """
    d = np.asarray(d, dtype=np.float32)
    check(d.ndim == 2, "split()", "d", "an (H, W) displacement map", d.shape)
    check(bool(np.isfinite(d).all()), "split()", "d", "finite", "NaN/Inf")
    size = filter_size(max(d.shape)) if size is None else int(size)
    low = gaussian(d, size).astype(np.float32)
    return Bands(low=low, high=(d - low).astype(np.float32), size=size)


@dataclass(frozen=True, eq=False)
class SizeChoice:
    """Result of :func:`choose_filter_size`.

    Attributes
    ----------
    size: the chosen kernel width (texels).
    sizes: (K,) candidate widths, increasing.
    widths: (K,) width of the |D_H| histogram (mm) at each candidate (``coverage`` quantile).
    slopes: (K,) d log(width) / d log(size) (central differences, one-sided at the ends).
    low_widths: (K,) the same width for |D_L - median(D_L)|, the broad band (Fig. 4.2).
    hist_edges: (B + 1,) common bin edges (mm) of the |D_H| histograms.
    hists: (K, B) pixel counts of |D_H| per candidate.
    """

    size: int
    sizes: np.ndarray
    widths: np.ndarray
    slopes: np.ndarray
    low_widths: np.ndarray
    hist_edges: np.ndarray
    hists: np.ndarray


def _hist_quantile(counts: np.ndarray, edges: np.ndarray, q: float) -> float:
    cdf = np.cumsum(counts) / max(1, counts.sum())
    i = int(np.searchsorted(cdf, q))
    i = min(i, len(counts) - 1)
    prev = cdf[i - 1] if i > 0 else 0.0
    frac = (q - prev) / max(cdf[i] - prev, 1e-12)
    return float(edges[i] + np.clip(frac, 0.0, 1.0) * (edges[i + 1] - edges[i]))


def choose_filter_size(d: np.ndarray, sizes=None, coverage: float = 0.99,
                       bins: int = 4096) -> SizeChoice:
    """Pick the Gaussian kernel width from the band histograms (4.6, Fig. 4.2).

    For each candidate width k, split D, histogram |D_H| and read its width w(k) (the
    ``coverage`` quantile from the cumulative counts). The chosen k minimizes the log-log
    slope of w(k): the plateau where D_H already holds all fine detail and no medium
    structure yet (see the module docstring). Because w saturates again once k is so large
    that D_H holds all of D, the first local minimum of the slope is taken (the global
    minimum when there is none). ``sizes`` defaults to the odd widths from 3 to
    max(31, 4 x :func:`filter_size`), at most half the map's side.
    """
    d = np.asarray(d, dtype=np.float32)
    check(d.ndim == 2 and min(d.shape) >= 8, "choose_filter_size()", "d", "an (H, W) map, H, W >= 8",
          d.shape)
    check(0.5 < coverage < 1.0, "choose_filter_size()", "coverage", "in (0.5, 1)", coverage)
    if sizes is None:
        top = min(max(31, 4 * filter_size(max(d.shape))), min(d.shape) // 2)
        sizes = np.arange(3, max(top, 7) + 1, 2)
    sizes = np.asarray(sorted(int(s) for s in sizes))
    check(len(sizes) >= 3 and bool((sizes % 2 == 1).all()) and sizes[0] >= 1, "choose_filter_size()",
          "sizes", "at least 3 odd widths >= 1", sizes.tolist())
    highs, lows = [], []
    for s in sizes:
        b = split(d, int(s))
        highs.append(np.abs(b.high).ravel())
        lows.append(np.abs(b.low - np.median(b.low)).ravel())
    top = max(float(max(h.max() for h in highs)), 1e-12)
    edges = np.linspace(0.0, top * (1 + 1e-6), bins + 1)
    hists = np.stack([np.histogram(h, bins=edges)[0] for h in highs])
    widths = np.array([_hist_quantile(c, edges, coverage) for c in hists])
    low_top = max(float(max(v.max() for v in lows)), 1e-12)
    low_edges = np.linspace(0.0, low_top * (1 + 1e-6), bins + 1)
    low_widths = np.array([_hist_quantile(np.histogram(v, bins=low_edges)[0], low_edges, coverage)
                           for v in lows])
    lw = np.log(np.maximum(widths, 1e-30))
    slopes = np.gradient(lw, np.log(sizes.astype(np.float64)))
    best = int(np.argmin(slopes))
    for i in range(1, len(sizes) - 1):  # the first plateau: at very large k, D_H -> D and w saturates too
        if slopes[i] <= slopes[i - 1] and slopes[i] <= slopes[i + 1]:
            best = i
            break
    return SizeChoice(size=int(sizes[best]), sizes=sizes, widths=widths, slopes=slopes,
                      low_widths=low_widths, hist_edges=edges, hists=hists)


@dataclass(frozen=True)
class Encoding:
    """Network-range encoding of the bands (4.6).

    Attributes
    ----------
    high_gain: D_H scale, 64 (seed): ``e_H = high_gain * D_H`` (mm).
    low_scale_mm: sigmoid scale: ``e_L = 1 / (1 + exp(-D_L / low_scale_mm))`` in (0, 1).
    """

    high_gain: float = HIGH_GAIN
    low_scale_mm: float = 1.0

    def __post_init__(self) -> None:
        check(self.high_gain > 0, "Encoding()", "high_gain", "> 0", self.high_gain)
        check(self.low_scale_mm > 0, "Encoding()", "low_scale_mm", "> 0", self.low_scale_mm)

    def encode_high(self, high_mm: np.ndarray) -> np.ndarray:
        return (np.asarray(high_mm, dtype=np.float32) * np.float32(self.high_gain)).astype(np.float32)

    def decode_high(self, e: np.ndarray) -> np.ndarray:
        return (np.asarray(e, dtype=np.float32) / np.float32(self.high_gain)).astype(np.float32)

    def encode_low(self, low_mm: np.ndarray) -> np.ndarray:
        x = np.asarray(low_mm, dtype=np.float64) / self.low_scale_mm
        return (0.5 * (1.0 + np.tanh(0.5 * x))).astype(np.float32)  # = sigmoid(x), no overflow

    def decode_low(self, e: np.ndarray) -> np.ndarray:
        e = np.asarray(e, dtype=np.float64)
        check(bool(((e > 0) & (e < 1)).all()), "Encoding.decode_low()", "e", "in (0, 1) (open)",
              f"range [{e.min()}, {e.max()}]")
        return (self.low_scale_mm * (np.log(e) - np.log1p(-e))).astype(np.float32)

    def encode(self, bands: Bands) -> tuple[np.ndarray, np.ndarray]:
        """(e_L, e_H), both (H, W) float32."""
        return self.encode_low(bands.low), self.encode_high(bands.high)

    def decode(self, e_low: np.ndarray, e_high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(D_L, D_H) in mm from the encoded maps."""
        return self.decode_low(e_low), self.decode_high(e_high)


def encode(bands: Bands, enc: Encoding = Encoding()) -> tuple[np.ndarray, np.ndarray]:
    """``enc.encode(bands)``: (sigmoid(D_L / s), 64 D_H)."""
    return enc.encode(bands)


def decode(e_low: np.ndarray, e_high: np.ndarray, enc: Encoding = Encoding()) -> tuple[np.ndarray, np.ndarray]:
    """``enc.decode(e_low, e_high)``: (D_L, D_H) in mm."""
    return enc.decode(e_low, e_high)
