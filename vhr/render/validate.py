"""Validation of the simulated light stage: linearity and environment convergence.

- Linearity (superposition of light): for a random non-negative pattern over the dome's
  LEDs, a direct Mitsuba render with those LEDs on must equal the weighted sum of the
  single-LED OLAT renders. The one-pass OLAT integrator renders the dome with one LED per
  condition; the direct render gets the same total number of light samples per pixel
  (``spp x n_leds``).
- Convergence: relighting the OLAT sets of the 41-, 146- and 931-condition domes with an
  HDRI vs Mitsuba's direct render of the subject under that ``envmap``: the relative
  error must fall as the number of conditions grows (the dome's angular resolution).
  An ``envmap`` is infinitely far away but the seed's dome has an 8 m diameter: a point
  of the subject 10 cm closer to an LED receives (4 / 3.9)^2 = 5 % more of its light.
  That near-field error (about 1.5 % on a head-sized sphere, whatever the number of
  conditions) would hide the angular convergence, so the convergence numbers
  (``env_err_<n>``) use each dome's LED layout and grouping scaled to a far-field
  sphere (x100, the same solid angles), and the 8 m numbers are reported beside them.

Errors are relative L1 over the image, ``sum |a - b| / sum |b|``, after a 2x2 box
downsampling. All renders use Mitsuba's ``multijitter`` sampler (stratified pixel positions): with
independent samples, the pores' and texture's aliasing noise would hide the small errors
linearity is about. Multijitter rounds sample counts to a near-square grid (32 -> 35); the
numbers are reported with the counts actually used. Below 32 spp the independent sampler
is used instead, because a coarse multijitter grid's strata correlate across the one-pass
loop's light samples and bias the relighting at many conditions.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from vhr.render.envmap import env_weights, load_hdri
from vhr.render.olat import render_envmap, render_olat, render_patterns
from vhr.render.relighting import relight
from vhr.stage.camera import Camera
from vhr.stage.dome import Dome
from vhr.stage.patterns import from_weights


def rel_l1(a: np.ndarray, b: np.ndarray, pool: int = 2) -> float:
    """sum |a - b| / sum |b| after pool x pool box averaging (H, W divisible or cropped)."""
    def p(x):
        h, w = (x.shape[0] // pool) * pool, (x.shape[1] // pool) * pool
        x = x[:h, :w]
        return x.reshape(h // pool, pool, w // pool, pool, -1).mean(axis=(1, 3))
    a2, b2 = p(np.asarray(a, np.float64)), p(np.asarray(b, np.float64))
    return float(np.abs(a2 - b2).sum() / max(np.abs(b2).sum(), 1e-30))


SAMPLER = "multijitter"  # from 32 spp up; see the module docstring


@dataclass(frozen=True)
class StageValidation:
    """Results of :func:`validate_stage` (relative L1 errors, seconds)."""

    linearity_rel_err: float
    linearity_flux_err: float
    env_err: dict[int, float]
    env_err_near: dict[int, float]
    hdri: str
    res: int
    spp: int
    seconds: dict[str, float] = field(default_factory=dict)
    sampler: str = SAMPLER

    def last_line(self) -> str:
        e = self.env_err
        return (f"linearity_rel_err={self.linearity_rel_err:.4g} env_err_41={e[41]:.4g} "
                f"env_err_146={e[146]:.4g} env_err_931={e[931]:.4g}")

    def table(self) -> str:
        rows = [("check", "value", "seconds"),
                (f"linearity rel. L1 (931 single-LED OLATs at {self.spp} spp {self.sampler} vs direct)", f"{self.linearity_rel_err:.4%}", f"{self.seconds.get('linearity', 0):.1f}"),
                ("linearity total-flux error", f"{self.linearity_flux_err:.4%}", "")]
        for n, v in sorted(self.env_err.items()):
            rows.append((f"env rel. L1, {n} conditions, far field ({self.hdri})", f"{v:.4%}", f"{self.seconds.get(f'env_{n}', 0):.1f}"))
        for n, v in sorted(self.env_err_near.items()):
            rows.append((f"env rel. L1, {n} conditions, 8 m dome (near field)", f"{v:.4%}", f"{self.seconds.get(f'near_{n}', 0):.1f}"))
        w = [max(len(r[i]) for r in rows) for i in range(3)]
        lines = [" | ".join(r[i].ljust(w[i]) for i in range(3)) for r in rows]
        lines.insert(1, "-+-".join("-" * x for x in w))
        return "\n".join(lines)


def validation_camera(res: int) -> Camera:
    """A frontal camera 0.9 m away framing a head."""
    return Camera.look_at("val", [0.0, 0.02, 0.9], [0.0, 0.0, 0.0], width=res, height=res, fov_deg=20.0)


def sampler_count(spp: int, sampler: str = SAMPLER) -> int:
    """The sample count the validation's sampler uses for a requested ``spp``; for
    ``multijitter`` an a x ceil(spp / a) grid with a = floor(sqrt(spp)) (32 -> 35, 64 -> 64;
    checked against the plugin's ``sample_count()`` in tests/test_envmap.py)."""
    if sampler != "multijitter":
        return int(spp)
    a = max(1, int(np.floor(np.sqrt(int(spp)))))
    return int(a * -(-int(spp) // a))


def far_field(dome: Dome, factor: float = 100.0) -> Dome:
    """The same LED directions, grouping and solid angles on a sphere ``factor`` x larger."""
    return Dome(f"{dome.name}-far", dome.diameter * factor, dome.led_positions * factor,
                dome.led_radius * factor, dome.led_radiance, dome.banks)


def validate_stage(parts, res: int = 64, spp: int = 32, hdri: str = "courtyard", seed: int = 0,
                   domes: dict[int, Dome] | None = None, ref_spp: int | None = None,
                   near_field: bool = True, show_progress: bool = True) -> StageValidation:
    """Run both checks on ``parts`` (the subject) and return the numbers.

    domes: {n_conditions: Dome}; default the seed's 41 (ndt-931), 146 (ndt-146) and the
    931 LEDs one per condition. The linearity check uses the largest.
    """
    from vhr.stage.presets import load_stage

    cam = validation_camera(res)
    secs: dict[str, float] = {}
    sampler = SAMPLER if spp >= 32 else "independent"
    spp = sampler_count(spp, sampler)
    if domes is None:
        base = load_stage("ndt-931")
        domes = {41: base, 146: load_stage("ndt-146"), 931: base.regroup(base.n_leds)}
    # -- linearity --------------------------------------------------------------------
    t = time.perf_counter()
    single = domes[max(domes)]
    rng = np.random.default_rng(seed)
    w = np.zeros(single.n_leds)
    w[single.active_leds] = rng.uniform(0.0, 1.0, size=len(single.active_leds))
    olat = render_olat(parts, single, cam, spp=spp, seed=seed, show_progress=show_progress, sampler=sampler)
    by_olat = relight(olat, np.array([w[b].mean() for b in single.banks]))
    pattern = from_weights(single, _bank_constant(single, w), "random")
    direct = render_patterns(parts, single, cam, [pattern], spp=sampler_count(spp * single.n_conditions, sampler),
                             seed=seed + 1, show_progress=False, sampler=sampler)[0]
    lin = rel_l1(by_olat, direct)
    flux = float(abs(by_olat.sum() - direct.sum()) / max(direct.sum(), 1e-30))
    secs["linearity"] = time.perf_counter() - t
    # -- convergence ------------------------------------------------------------------
    img = load_hdri(hdri)
    t = time.perf_counter()
    ref = render_envmap(parts, cam, img, spp=sampler_count(ref_spp or max(8192, 8 * spp), sampler), seed=seed + 2,
                        sampler=sampler)
    secs["env_reference"] = time.perf_counter() - t
    errs, near = {}, {}
    for n, dome in sorted(domes.items()):
        t = time.perf_counter()
        fdome = far_field(dome)
        st = render_olat(parts, fdome, cam, spp=spp, seed=seed + 3, show_progress=show_progress, sampler=sampler)
        errs[n] = rel_l1(relight(st, env_weights(fdome, img), fdome.condition_power), ref)
        secs[f"env_{n}"] = time.perf_counter() - t
        if near_field:
            t = time.perf_counter()
            st = olat if dome is single else render_olat(parts, dome, cam, spp=spp, seed=seed + 3,
                                                         show_progress=show_progress, sampler=sampler)
            near[n] = rel_l1(relight(st, env_weights(dome, img), dome.condition_power), ref)
            secs[f"near_{n}"] = time.perf_counter() - t
    return StageValidation(lin, flux, errs, near, str(hdri), res, spp, secs, sampler)


def _bank_constant(dome: Dome, w: np.ndarray) -> np.ndarray:
    """Per-LED weights with each condition's LEDs at their condition's mean (LEDs outside
    conditions off): the patterns an OLAT basis of that dome represents exactly."""
    out = np.zeros(dome.n_leds)
    for b in dome.banks:
        out[b] = w[b].mean()
    return out
