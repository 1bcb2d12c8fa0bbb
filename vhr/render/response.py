"""Camera response: exposure, sensor noise, tone curve and quantization (seed 3.6, 5.2.1).

A :class:`CameraResponse` turns a linear radiance image into what a camera records::

    linear radiance --Exposure--> signal (1.0 = full well) --SensorNoise--> noisy signal
        --curve.apply--> encoded value in [0, 1] --Quantize--> 8/12/16-bit code values

Curves map linear in [0, 1] to encoded in [0, 1] with ``apply`` and back with ``invert``:
:class:`LinearCurve`, :class:`SRGBCurve` (IEC 61966-2-1 through colour-science) and
:class:`DualGammaCurve`, the seed's eq. 5.1 (section 5.2.1), which *linearizes* a
consumer camcorder's pixel value I (encoded, in [0, 1]) as

    I' = (1 - I) I^g1 + I I^g2,

so ``invert`` is that formula and ``apply`` its numerical inverse. Arrays of any shape
are accepted; float32 input stays float32, anything else comes back as float64.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vhr.errors import InputError, check
from vhr.io.images import srgb_decode, srgb_encode

__all__ = ["LinearCurve", "SRGBCurve", "DualGammaCurve", "Exposure", "SensorNoise", "Quantize",
           "CameraResponse", "by_name"]


def _f64(x) -> tuple[np.ndarray, np.dtype]:
    a = np.asarray(x)
    out_dtype = np.float32 if a.dtype == np.float32 else np.float64
    return a.astype(np.float64, copy=False), out_dtype


# -- tone curves ----------------------------------------------------------------------------
@dataclass(frozen=True)
class LinearCurve:
    """The identity curve (a linear raw sensor); values are clipped to [0, 1]."""

    name: str = field(default="linear", init=False)

    def apply(self, linear) -> np.ndarray:
        """Encoded (same shape) of linear values; clipped to [0, 1]."""
        x, dt = _f64(linear)
        return np.clip(x, 0.0, 1.0).astype(dt)

    def invert(self, encoded) -> np.ndarray:
        """Linear (same shape) of encoded values in [0, 1]."""
        x, dt = _f64(encoded)
        return np.clip(x, 0.0, 1.0).astype(dt)


@dataclass(frozen=True)
class SRGBCurve:
    """The sRGB transfer function (:func:`vhr.io.images.srgb_encode` / ``srgb_decode``)."""

    name: str = field(default="srgb", init=False)

    def apply(self, linear) -> np.ndarray:
        x, dt = _f64(linear)
        return srgb_encode(x).astype(dt)

    def invert(self, encoded) -> np.ndarray:
        x, dt = _f64(encoded)
        return srgb_decode(x).astype(dt)


@dataclass(frozen=True)
class DualGammaCurve:
    """The seed's dual gamma curve, eq. 5.1: linear = (1 - I) I^g1 + I I^g2.

    g1 is the gamma of the dark end, g2 of the bright end; the seed fits them so relit
    OLAT exemplars match the first interview frame. ``invert`` evaluates eq. 5.1 on an
    encoded pixel I; ``apply`` solves it for I by safeguarded Newton steps (to 1e-7 in
    linear, usually 1e-15). The constructor refuses (g1, g2) for which eq. 5.1 is not
    strictly increasing on [0, 1] (e.g. g1 = 0.1, g2 = 5), i.e. not invertible.
    """

    g1: float
    g2: float
    name: str = field(default="dual-gamma", init=False)

    def __post_init__(self) -> None:
        where = "DualGammaCurve()"
        for p in ("g1", "g2"):
            v = getattr(self, p)
            check(isinstance(v, (int, float, np.floating, np.integer)) and np.isfinite(v) and 0 < v <= 20,
                  where, p, "a number in (0, 20]", v)
        grid = np.linspace(0.0, 1.0, 20001)
        f = self.invert(grid)
        check(bool(np.all(np.diff(f) > 0)), where, "g1, g2",
              "parameters for which (1 - I) I^g1 + I I^g2 is strictly increasing on [0, 1] "
              "(true e.g. for g1, g2 >= 1)", (self.g1, self.g2))

    def invert(self, encoded) -> np.ndarray:
        """Eq. 5.1: linear (same shape) of encoded pixel values I (clipped to [0, 1])."""
        v, dt = _f64(encoded)
        v = np.clip(v, 0.0, 1.0)
        return ((1.0 - v) * v**self.g1 + v * v**self.g2).astype(dt)

    def _deriv(self, v: np.ndarray) -> np.ndarray:
        """d(eq. 5.1)/dI at encoded values v."""
        g1, g2 = self.g1, self.g2
        with np.errstate(divide="ignore", invalid="ignore"):
            d = -(v**g1) + (1.0 - v) * g1 * v ** (g1 - 1.0) + (1.0 + g2) * v**g2
        return d

    def apply(self, linear, tol: float = 1e-12, max_iter: int = 100) -> np.ndarray:
        """Encoded I (same shape) with eq. 5.1(I) = linear; linear is clipped to [0, 1]."""
        y, dt = _f64(linear)
        y = np.clip(y, 0.0, 1.0)
        flat = y.reshape(-1)
        lo = np.zeros_like(flat)
        hi = np.ones_like(flat)
        # a good start: the curve's effective gamma at the target's brightness
        g = (1.0 - flat) * self.g1 + flat * self.g2
        x = flat ** (1.0 / g)
        active = np.ones(flat.shape, dtype=bool)
        for _ in range(max_iter):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            xa = x[idx]
            fa = self.invert(xa) - flat[idx]
            above = fa > 0
            hi[idx] = np.where(above, xa, hi[idx])
            lo[idx] = np.where(above, lo[idx], xa)
            d = self._deriv(xa)
            with np.errstate(divide="ignore", invalid="ignore"):
                step = xa - fa / d
            bad = ~np.isfinite(step) | (step <= lo[idx]) | (step >= hi[idx])
            new = np.where(bad, 0.5 * (lo[idx] + hi[idx]), step)
            x[idx] = new
            done = (np.abs(fa) <= tol) | (hi[idx] - lo[idx] <= 1e-15)
            x[idx[done]] = xa[done]
            active[idx[done]] = False
        x = np.where(flat <= 0.0, 0.0, np.where(flat >= 1.0, 1.0, x))
        return x.reshape(y.shape).astype(dt)


Curve = LinearCurve | SRGBCurve | DualGammaCurve


def by_name(name: str) -> Curve:
    """A curve from ``"linear"``, ``"srgb"`` or ``"dual-gamma:g1,g2"`` (e.g. ``"dual-gamma:1.8,2.4"``)."""
    valid = "'linear', 'srgb' or 'dual-gamma:g1,g2' (e.g. 'dual-gamma:1.8,2.4')"
    check(isinstance(name, str), "response.by_name()", "name", valid, name)
    key = name.strip().lower()
    if key == "linear":
        return LinearCurve()
    if key in ("srgb", "s-rgb"):
        return SRGBCurve()
    if key.startswith("dual-gamma:"):
        parts = key.split(":", 1)[1].split(",")
        try:
            g1, g2 = (float(p) for p in parts)
        except ValueError:
            raise InputError(f"response.by_name(): 'name' must be {valid}, got {name!r}") from None
        return DualGammaCurve(g1, g2)
    raise InputError(f"response.by_name(): 'name' must be {valid}, got {name!r}")


# -- exposure, noise, quantization ---------------------------------------------------------
@dataclass(frozen=True)
class Exposure:
    """Scale linear radiance to sensor signal: ``signal = radiance * gain * exposure_ms / reference_ms``.

    reference_ms: the shutter time at which radiance 1.0 fills the well at gain 1 (a
    calibration constant of the simulated stage); gain: ISO / analogue gain (the noise
    model sees the correspondingly smaller electron count, see :class:`CameraResponse`).
    """

    exposure_ms: float = 1.0
    gain: float = 1.0
    reference_ms: float = 1.0

    def __post_init__(self) -> None:
        for p in ("exposure_ms", "gain", "reference_ms"):
            v = getattr(self, p)
            check(np.isfinite(v) and v > 0, "Exposure()", p, "> 0", v)

    @property
    def scale(self) -> float:
        return float(self.gain * self.exposure_ms / self.reference_ms)

    def apply(self, radiance) -> np.ndarray:
        x, dt = _f64(radiance)
        return (x * self.scale).astype(dt)

    def invert(self, signal) -> np.ndarray:
        x, dt = _f64(signal)
        return (x / self.scale).astype(dt)


@dataclass(frozen=True)
class SensorNoise:
    """Poisson shot noise plus Gaussian read noise on a signal where 1.0 = full well.

    ``out = (Poisson(s * full_well) + Normal(0, read_noise)) / full_well``, so the mean is
    s and the variance ``s / full_well + (read_noise / full_well)^2``.

    full_well: electrons at signal 1.0 (the photon-transfer gain); read_noise: electrons
    RMS; seed: seed of the numpy Generator used when ``apply`` gets no ``rng``.
    """

    full_well: float = 10000.0
    read_noise: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        check(np.isfinite(self.full_well) and self.full_well > 0, "SensorNoise()", "full_well", "> 0 electrons",
              self.full_well)
        check(np.isfinite(self.read_noise) and self.read_noise >= 0, "SensorNoise()", "read_noise",
              ">= 0 electrons", self.read_noise)

    def variance(self, signal) -> np.ndarray:
        """Expected variance of ``apply(signal)``."""
        s = np.clip(np.asarray(signal, dtype=np.float64), 0.0, None)
        return s / self.full_well + (self.read_noise / self.full_well) ** 2

    def apply(self, signal, rng: np.random.Generator | int | None = None, full_well: float | None = None) -> np.ndarray:
        """A noisy copy (same shape); ``rng`` a Generator or seed (default ``self.seed``)."""
        x, dt = _f64(signal)
        g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(self.seed if rng is None else rng)
        fw = self.full_well if full_well is None else float(full_well)
        electrons = g.poisson(np.clip(x, 0.0, None) * fw).astype(np.float64)
        if self.read_noise > 0:
            electrons += g.normal(0.0, self.read_noise, size=x.shape)
        return (electrons / fw).astype(dt)


@dataclass(frozen=True)
class Quantize:
    """Round encoded values in [0, 1] to ``bits``-bit codes (8, 10, 12, 14 or 16)."""

    bits: int = 8

    def __post_init__(self) -> None:
        check(self.bits in (8, 10, 12, 14, 16), "Quantize()", "bits", "one of 8, 10, 12, 14, 16", self.bits)

    @property
    def levels(self) -> int:
        return (1 << self.bits) - 1

    def codes(self, encoded) -> np.ndarray:
        """Integer codes (uint8 for 8 bits, else uint16), same shape."""
        x = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
        return np.rint(x * self.levels).astype(np.uint8 if self.bits == 8 else np.uint16)

    def decode(self, codes) -> np.ndarray:
        """Encoded float64 values in [0, 1] of integer codes."""
        return np.asarray(codes, dtype=np.float64) / self.levels

    def apply(self, encoded) -> np.ndarray:
        """Encoded values snapped to the code grid (float, same shape)."""
        x, dt = _f64(encoded)
        return self.decode(self.codes(x)).astype(dt)


# -- pipeline ------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraResponse:
    """linear radiance -> exposure -> noise -> curve -> quantize (seed 3.6, 5.2.1).

    curve: a tone curve or its name (:func:`by_name`); noise: None for a noiseless
    camera; bits: None to skip quantization. Images are (H, W) or (H, W, C) (any shape).
    """

    curve: Curve = field(default_factory=LinearCurve)
    exposure: Exposure = field(default_factory=Exposure)
    noise: SensorNoise | None = None
    bits: int | None = 8

    def __post_init__(self) -> None:
        if isinstance(self.curve, str):
            object.__setattr__(self, "curve", by_name(self.curve))
        check(isinstance(self.curve, (LinearCurve, SRGBCurve, DualGammaCurve)), "CameraResponse()", "curve",
              "a LinearCurve, SRGBCurve, DualGammaCurve or a by_name() string", self.curve)
        check(isinstance(self.exposure, Exposure), "CameraResponse()", "exposure", "an Exposure", self.exposure)
        check(self.noise is None or isinstance(self.noise, SensorNoise), "CameraResponse()", "noise",
              "None or a SensorNoise", self.noise)
        check(self.bits is None or self.bits in (8, 10, 12, 14, 16), "CameraResponse()", "bits",
              "None or one of 8, 10, 12, 14, 16", self.bits)

    @classmethod
    def for_camera(cls, camera, curve: Curve | str = "srgb", reference_ms: float = 1.0, gain: float = 1.0,
                   **kw) -> "CameraResponse":
        """A response using ``camera.exposure_ms`` (a :class:`~vhr.stage.camera.Camera`)."""
        return cls(curve=curve, exposure=Exposure(float(camera.exposure_ms), gain, reference_ms), **kw)

    def signal(self, linear, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """Exposed (and noisy, if ``noise``) signal before the curve, same shape."""
        s = self.exposure.apply(linear)
        if self.noise is not None:
            # gain amplifies after the photons are collected: full scale is full_well / gain electrons
            s = self.noise.apply(s, rng=rng, full_well=self.noise.full_well / self.exposure.gain)
        return s

    def apply(self, linear, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """Encoded values in [0, 1] (on the code grid when ``bits``), same shape as ``linear``."""
        e = self.curve.apply(self.signal(linear, rng))
        return e if self.bits is None else Quantize(self.bits).apply(e)

    def codes(self, linear, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """Integer code values (uint8 / uint16) of :meth:`apply`; needs ``bits``."""
        check(self.bits is not None, "CameraResponse.codes()", "bits", "set (8, 10, 12, 14 or 16)", self.bits)
        return Quantize(self.bits).codes(self.curve.apply(self.signal(linear, rng)))

    def invert(self, encoded) -> np.ndarray:
        """Linear radiance estimate of encoded values (or integer codes, if ``bits``)."""
        a = np.asarray(encoded)
        if np.issubdtype(a.dtype, np.integer):
            check(self.bits is not None, "CameraResponse.invert()", "encoded", "floats in [0, 1] when bits is None",
                  a.dtype)
            a = Quantize(self.bits).decode(a)
        return self.exposure.invert(self.curve.invert(a))
