"""Lighting patterns: weights over a dome's LEDs (seed 3.6, 5.1, 5.2.1; Ma et al. 2007).

A :class:`Pattern` is one array of per-LED, per-channel intensities in [0, 1] (1 = the
LED fully on). The same objects drive the simulator (``vhr.render``) and the HID dome
controller (``vhr.hardware``, which quantizes them to 16 bits).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhr.errors import InputError, check
from vhr.stage.dome import Dome

COLORS: dict[str, tuple[float, float, float]] = {
    "white": (1.0, 1.0, 1.0),
    "blue": (0.0, 0.0, 1.0),  # the seed's flat blue capture light (3.6)
    "red": (1.0, 0.0, 0.0),
    "green": (0.0, 1.0, 0.0),
}
GRADIENT_AXES = ("x", "y", "z", "full")


@dataclass(frozen=True, eq=False)
class Pattern:
    """Per-LED intensities of one lighting state.

    Attributes
    ----------
    weights: (N, 3) float64 in [0, 1]: RGB intensity of each of the dome's N LEDs.
    name: label, e.g. ``olat-7``, ``flat-blue``, ``gradient-x``.
    """

    weights: np.ndarray
    name: str = "custom"

    def __post_init__(self) -> None:
        w = np.asarray(self.weights, dtype=np.float64)
        if w.ndim == 1:
            w = np.repeat(w[:, None], 3, axis=1)
        where = f"Pattern({self.name!r})"
        check(w.ndim == 2 and w.shape[1] == 3, where, "weights", "an (N,) or (N, 3) array", w.shape)
        if not np.isfinite(w).all():
            bad = int(np.flatnonzero(~np.isfinite(w).all(axis=1))[0])
            raise InputError(f"{where}: 'weights' must be finite, got NaN/Inf at LED {bad}")
        check(w.min() >= 0.0, where, "weights", "in [0, 1] (non-negative)", float(w.min()))
        check(w.max() <= 1.0 + 1e-9, where, "weights", "in [0, 1] (1 = LED fully on)", float(w.max()))
        w = np.clip(w, 0.0, 1.0)
        w.setflags(write=False)
        object.__setattr__(self, "weights", w)

    @property
    def n_leds(self) -> int:
        return len(self.weights)

    def check_dome(self, dome: Dome) -> None:
        if self.n_leds != dome.n_leds:
            raise InputError(f"Pattern({self.name!r}): has {self.n_leds} LEDs but dome {dome.name!r} has {dome.n_leds}")

    def quantize(self, bits: int = 16) -> np.ndarray:
        """(N, 3) unsigned integer levels as the dome controller receives them."""
        top = (1 << bits) - 1
        return np.rint(self.weights * top).astype(np.uint16 if bits <= 16 else np.uint32)

    @classmethod
    def from_levels(cls, levels: np.ndarray, bits: int = 16, name: str = "custom") -> "Pattern":
        return cls(np.asarray(levels, dtype=np.float64) / ((1 << bits) - 1), name)

    def condition_weights(self, dome: Dome) -> np.ndarray:
        """(C, 3) mean weight over each condition's LEDs (exact for bank-constant patterns)."""
        self.check_dome(dome)
        return np.array([self.weights[b].mean(0) for b in dome.banks])

    def is_bank_constant(self, dome: Dome, tol: float = 1e-9) -> bool:
        """True when every condition's LEDs share one weight and LEDs outside conditions are off."""
        self.check_dome(dome)
        off = dome.condition_of_led < 0
        if off.any() and self.weights[off].max() > tol:
            return False
        return all(np.ptp(self.weights[b], axis=0).max() <= tol for b in dome.banks)

    def __mul__(self, s: float) -> "Pattern":
        return Pattern(self.weights * float(s), f"{self.name}*{s:g}")


def _rgb(color) -> np.ndarray:
    if isinstance(color, str):
        if color not in COLORS:
            raise InputError(f"flat(): 'color' must be one of {sorted(COLORS)} or an RGB triple, got {color!r}")
        return np.asarray(COLORS[color])
    c = np.asarray(color, dtype=np.float64).reshape(-1)
    check(c.size == 3 and np.isfinite(c).all() and c.min() >= 0 and c.max() <= 1, "flat()", "color",
          "a name or an RGB triple in [0, 1]", color)
    return c


def olat(dome: Dome, condition: int, color="white") -> Pattern:
    """Condition ``condition``'s bank on, everything else off."""
    check(0 <= int(condition) < dome.n_conditions, "olat()", "condition", f"in [0, {dome.n_conditions - 1}]", condition)
    w = np.zeros((dome.n_leds, 3))
    w[dome.banks[int(condition)]] = _rgb(color)
    return Pattern(w, f"olat-{int(condition)}")


def olat_sequence(dome: Dome, color="white") -> list[Pattern]:
    """All of the dome's conditions, one pattern each, in condition order."""
    return [olat(dome, i, color) for i in range(dome.n_conditions)]


def flat(dome: Dome, color="white", level: float = 1.0) -> Pattern:
    """Every LED on with one colour: white, or the seed's flat blue capture light (3.6)."""
    check(0.0 <= level <= 1.0, "flat()", "level", "in [0, 1]", level)
    name = color if isinstance(color, str) else "rgb"
    return Pattern(np.tile(_rgb(color) * level, (dome.n_leds, 1)), f"flat-{name}")


def gradient(dome: Dome, axis: str) -> Pattern:
    """Spherical gradient illumination (Ma et al. 2007): (1 + d_axis) / 2, or all on for "full"."""
    if axis not in GRADIENT_AXES:
        raise InputError(f"gradient(): 'axis' must be one of {list(GRADIENT_AXES)}, got {axis!r}")
    if axis == "full":
        return flat(dome)
    k = "xyz".index(axis)
    w = 0.5 * (1.0 + dome.led_directions[:, k])
    return Pattern(np.repeat(w[:, None], 3, axis=1), f"gradient-{axis}")


def interview(dome: Dome, key_elevation_deg: float = 35.0, softness: float = 1.0,
              floor_level: float = 0.08) -> Pattern:
    """Soft, left-right symmetric interview lighting from the front and above (seed 5.1).

    A broad cosine lobe around the frontal direction raised by ``key_elevation_deg``
    (+Z is the subject's front, +Y up) with a dim floor fill; ``softness`` is the lobe's
    cosine exponent's inverse (1 = cosine lobe). Mirror-symmetric in X by construction.
    """
    check(softness > 0, "interview()", "softness", "> 0", softness)
    check(0.0 <= floor_level <= 1.0, "interview()", "floor_level", "in [0, 1]", floor_level)
    e = np.radians(key_elevation_deg)
    key = np.array([0.0, np.sin(e), np.cos(e)])
    d = dome.led_directions
    lobe = np.clip(d @ key, 0.0, 1.0) ** (1.0 / softness)
    w = np.clip(floor_level + (1.0 - floor_level) * lobe, 0.0, 1.0)
    w = np.where(d[:, 1] < -0.35, floor_level * 0.5, w)  # the floor/lap side stays dim
    return Pattern(np.repeat(w[:, None], 3, axis=1), "interview")


def from_weights(dome: Dome, weights, name: str = "custom") -> Pattern:
    """Arbitrary per-LED weights, (N,) or (N, 3), checked against the dome."""
    p = Pattern(weights, name)
    p.check_dome(dome)
    return p


def from_condition_weights(dome: Dome, weights, name: str = "conditions") -> Pattern:
    """A bank-constant pattern from (C,) or (C, 3) per-condition weights."""
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim == 1:
        w = np.repeat(w[:, None], 3, axis=1)
    check(w.shape == (dome.n_conditions, 3), "from_condition_weights()", "weights",
          f"shape ({dome.n_conditions},) or ({dome.n_conditions}, 3)", w.shape)
    out = np.zeros((dome.n_leds, 3))
    for i, b in enumerate(dome.banks):
        out[b] = w[i]
    return Pattern(out, name)


def by_name(dome: Dome, name: str) -> Pattern:
    """Parse a pattern name as the CLI accepts it: ``olat-<i>``, ``flat-<color>``,
    ``gradient-<x|y|z|full>``, ``interview``."""
    if name == "interview":
        return interview(dome)
    kind, _, arg = name.partition("-")
    if kind == "olat" and arg.isdigit():
        return olat(dome, int(arg))
    if kind == "flat":
        return flat(dome, arg or "white")
    if kind == "gradient":
        return gradient(dome, arg)
    raise InputError(f"pattern: 'name' must be one of interview, olat-<i>, flat-<{'|'.join(COLORS)}>, "
                     f"gradient-<{'|'.join(GRADIENT_AXES)}>, got {name!r}")
