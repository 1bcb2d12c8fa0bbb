"""The known light of the refinement: a dome pattern as Mitsuba emitters (seed 3.6's flat
static blue light in the capture sphere).

``light="envmap"`` turns the pattern into a lat-long map in which each LED's power
(weight x radiance x disk solid angle) is spread uniformly over the map pixels nearest it
(its Voronoi cell, cut at 1.5x the LED spacing so LED-free parts of the sphere stay dark):
the irradiance of the disk LEDs of :mod:`vhr.render.scene` to within a cell's extent, with
less Monte Carlo noise and no per-emitter cost. ``light="leds"`` uses the disks themselves.
"""

from __future__ import annotations

import numpy as np

from vhr.stage.dome import Dome
from vhr.stage.patterns import Pattern


def pattern_envmap(dome: Dome, pattern: Pattern, height: int = 64) -> np.ndarray:
    """(height, 2 height, 3) float32 lat-long map (vhr's convention, see
    :mod:`vhr.render.envmap`) carrying the pattern's LED power.

    Each map pixel goes to its nearest active LED if that LED is within 1.5x the median
    nearest-LED spacing (else it stays dark); an LED's power ``w x led_radiance x
    led_solid_angle`` is spread evenly over the solid angle of its pixels, so the map
    delivers each LED's power from (about) its direction.
    """
    from scipy.spatial import cKDTree

    from vhr.render.envmap import latlong_directions

    pattern.check_dome(dome)
    act = dome.active_leds if len(dome.active_leds) else np.arange(dome.n_leds)
    ld = dome.led_directions[act]
    d, sa = latlong_directions(int(height))
    d = d.reshape(-1, 3)
    sa = sa.reshape(-1)
    tree = cKDTree(ld)
    spacing = float(np.median(tree.query(ld, k=2)[0][:, 1])) if len(ld) > 1 else 2.0
    dist, near = tree.query(d, k=1)
    ok = dist <= 1.5 * spacing + 2.0 * np.pi / height
    area = np.bincount(near[ok], weights=sa[ok], minlength=len(act))
    power = pattern.weights[act] * dome.led_radiance * dome.led_solid_angle  # (L, 3)
    rad = np.where(area[:, None] > 0, power / np.maximum(area[:, None], 1e-30), 0.0)
    out = np.zeros((len(d), 3))
    out[ok] = rad[near[ok]]
    return out.reshape(int(height), 2 * int(height), 3).astype(np.float32)


def mono_weights(pattern: Pattern) -> np.ndarray:
    """(3,) channel weights that turn the pattern into a grey light for monochrome
    images: the LED colour's own channel mix (blue light: the blue channel)."""
    c = np.asarray(pattern.weights, dtype=np.float64).max(axis=0)
    return c / max(c.sum(), 1e-30)


def light_dict(dome: Dome, pattern: Pattern, light: str, env_height: int, mono_w: np.ndarray | None) -> dict:
    """Mitsuba scene entries of the known light (``light``: "envmap" or "leds"); for monochrome
    images the LEDs are made grey with the intensity ``weights @ mono_w`` (the albedo absorbs
    the sensor's gain)."""
    w = np.asarray(pattern.weights, dtype=np.float64)
    if mono_w is not None:
        w = np.repeat((w @ mono_w)[:, None], 3, axis=1)
    pat = Pattern(np.clip(w, 0.0, 1.0), pattern.name)
    if light == "envmap":
        from vhr.render.envmap import mitsuba_envmap

        return {"light": mitsuba_envmap(pattern_envmap(dome, pat, env_height))}
    from vhr.render.scene import led_shape

    return {f"led_{i:04d}": led_shape(dome, int(i), pat.weights[i] * dome.led_radiance)
            for i in np.flatnonzero(pat.weights.max(axis=1) > 0)}
