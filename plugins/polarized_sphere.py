"""``vhr_polarized_sphere``: a light stage's sphere of LEDs behind linear polarizers, in the
continuous limit, as one infinite emitter whose Mueller matrix polarizes.

Ma et al. 2007 and Ghosh et al. 2011 put a linear polarizer in front of every light of a
spherical light stage; the patterns are the spherical gradients (1 + w . axis) / 2 and
the full-on sphere. For those smooth patterns this emitter replaces the dome's LED disks
and their polarizer sheets with the limit they converge to (the dome fully on is
normalized to light the centre like a uniform environment of radiance 1,
:meth:`vhr.stage.dome.Dome.make`): radiance ``L(w) = scale * max(0, c0 + c . w)`` arriving
from direction ``w``, unpolarized light passed through an ideal linear polarizer whose
transmission axis ``a(w)`` (a unit vector orthogonal to ``w``) follows the arrangement:

- ``longitude``: along the meridians (lines of longitude about +Y), the projection of +Y
  onto the plane orthogonal to ``w`` (Ghosh et al. 2011's longitude pattern);
- ``latitude``: along the parallels, ``Y x w`` (Ghosh et al. 2011's latitude pattern);
- ``view``: Ma et al. 2007's single-view pattern for one camera: ``a`` is the mirror
  image of the camera's ``up`` vector in the half vector ``h = normalize(w + view)``,
  so that a mirror reflection of every light towards that camera is polarized along
  the camera's vertical;
- ``circular``: a right circular polarizer (a linear polarizer and a quarter-wave plate):
  an ideal mirror reverses the handedness at any angle of incidence, so a circular
  analyser of the emitted handedness blocks every mirror reflection, for every view;
- ``none``: no polarizer (unpolarized light of radiance ``L``).

The emitted Stokes vector is ``transmittance * L * (1, cos 2x, sin 2x, 0) / 2`` in the
polarizer's frame, i.e. the ideal polarizer passes half of the unpolarized light
(``none`` passes all of it). Its Mueller matrix is expressed in Mitsuba's implicit
Stokes basis of the propagation direction ``-w`` (``mueller.stokes_basis(-w)``), the basis
the integrators multiply BSDF Mueller matrices in, so the plugin works with Mitsuba's
``direct`` and ``path`` integrators in the ``*_polarized`` variants; in the other variants
it is an unpolarized environment of radiance ``L`` (times ``transmittance / 2`` unless the
arrangement is ``none``, like Mitsuba's ``polarizer`` BSDF there). Directions are sampled
uniformly over the sphere (the patterns are smooth).

Parameters
----------
.. list-table::
   * - c0, c
     - |float|, |vector| -- the pattern ``c0 + c . w`` (gradient x: c0 = 0.5, c = (0.5, 0, 0);
       full: c0 = 1, c = 0). Default full.
   * - scale
     - |float| -- radiance of the full-on sphere (default 1).
   * - arrangement
     - |string| -- ``longitude`` (default), ``latitude``, ``view``, ``circular`` or ``none``.
   * - view, up
     - |vector| -- for ``view``: unit direction from the subject to the camera, and the
       camera's up vector (orthogonal to ``view``).
   * - transmittance
     - |float| -- extra transmission of the polarizer for the light it passes (default 1).
   * - radius
     - |float| -- distance of the emitter's points from the origin, for shadow rays
       (default 1000 m, far outside any subject).

Example::

    mi.load_dict({"type": "vhr_polarized_sphere", "c0": 0.5, "c": [0.5, 0, 0],
                  "arrangement": "longitude"})
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

ARRANGEMENTS = ("longitude", "latitude", "view", "circular", "none")


def _vec(props, name: str, default) -> list[float]:
    if name in props:
        v = props[name]
        return [float(v[0]), float(v[1]), float(v[2])]
    return list(default)


_CLASSES: dict[str, type] = {}


def emitter_class() -> type:
    """The emitter class for the current variant (a Python plugin class subclasses one
    variant's ``mi.Emitter``, so vhr, which switches between its RGB and polarized
    variants, builds one class per variant)."""
    key = mi.variant()
    if key not in _CLASSES:
        _CLASSES[key] = type("PolarizedSphereEmitter", (mi.Emitter,), {k: v for k, v in _Methods.__dict__.items() if k not in ("__dict__", "__weakref__")})
    return _CLASSES[key]


class _Methods:
    """The methods of ``PolarizedSphereEmitter`` (see the module docstring)."""

    def __init__(self, props: mi.Properties):
        mi.Emitter.__init__(self, props)
        self.c0 = float(props.get("c0", 1.0))
        self.c = _vec(props, "c", (0.0, 0.0, 0.0))
        self.scale = float(props.get("scale", 1.0))
        self.transmittance = float(props.get("transmittance", 1.0))
        self.radius = float(props.get("radius", 1000.0))
        self.arrangement = str(props.get("arrangement", "longitude"))
        if self.arrangement not in ARRANGEMENTS:
            raise ValueError(f"vhr_polarized_sphere: 'arrangement' must be one of {ARRANGEMENTS}, "
                             f"got {self.arrangement!r}")
        self.view = _vec(props, "view", (0.0, 0.0, 1.0))
        self.up = _vec(props, "up", (0.0, 1.0, 0.0))
        self.m_flags = mi.EmitterFlags.Infinite

    # -- the model --------------------------------------------------------------------------
    def radiance(self, w: mi.Vector3f) -> mi.Float:
        """Unpolarized radiance arriving from world direction ``w`` (before the polarizer)."""
        g = self.c0 + self.c[0] * w.x + self.c[1] * w.y + self.c[2] * w.z
        return self.scale * dr.maximum(g, 0.0)

    def axis(self, w: mi.Vector3f) -> mi.Vector3f:
        """Unit transmission axis of the polarizer in front of direction ``w``."""
        if self.arrangement == "latitude":
            a = dr.cross(mi.Vector3f(0.0, 1.0, 0.0), w)
        elif self.arrangement == "view":
            v = mi.Vector3f(*self.view)
            u = mi.Vector3f(*self.up)
            h = dr.normalize(w + v)
            a = u - 2.0 * dr.dot(u, h) * h
        else:  # longitude (and a harmless axis for "none")
            a = mi.Vector3f(0.0, 1.0, 0.0) - w.y * w
        n = dr.norm(a)
        # at a pole (or opposite the camera for "view") the axis is undefined: any will do
        alt = dr.cross(w, mi.Vector3f(1.0, 0.0, 0.0))
        return dr.select(n > 1e-6, a / dr.maximum(n, 1e-12), dr.normalize(alt))

    def value(self, w: mi.Vector3f):
        """The emitter's Spectrum (a Mueller matrix in the polarized variants) for light
        arriving from ``w``, in ``mueller.stokes_basis(-w)``."""
        L = self.radiance(w)
        if self.arrangement == "none":
            return mi.Spectrum(L) if not mi.is_polarized else mi.mueller.depolarizer(mi.UnpolarizedSpectrum(L))
        if not mi.is_polarized:
            return mi.Spectrum(0.5 * self.transmittance * L)
        if self.arrangement == "circular":  # rotation invariant: no basis to align
            return mi.Spectrum(mi.mueller.right_circular_polarizer()) * (self.transmittance * L)
        k = -w  # the direction the light travels
        M = mi.mueller.linear_polarizer(mi.UnpolarizedSpectrum(self.transmittance * L))
        return mi.mueller.rotate_mueller_basis_collinear(M, k, self.axis(w), mi.mueller.stokes_basis(k))

    # -- the Emitter interface ----------------------------------------------------------------
    def eval(self, si, active=True):
        return self.value(-si.wi)

    def sample_direction(self, it, sample, active=True):
        d = mi.warp.square_to_uniform_sphere(sample)
        ds = dr.zeros(mi.DirectionSample3f)
        ds.p = it.p + d * self.radius
        ds.n = -d
        ds.d = d
        ds.dist = self.radius
        ds.pdf = mi.Float(dr.inv_four_pi)
        ds.delta = mi.Bool(False)
        ds.time = it.time
        ds.emitter = mi.EmitterPtr(self)
        return ds, self.value(d) * (4.0 * dr.pi)

    def pdf_direction(self, it, ds, active=True):
        return mi.Float(dr.inv_four_pi)

    def eval_direction(self, it, ds, active=True):
        return self.value(ds.d)

    def sample_wavelengths(self, si, sample, active=True):
        return mi.sample_rgb_spectrum(sample) if mi.is_spectral else (mi.Wavelength(0.0), mi.UnpolarizedSpectrum(1.0))

    def traverse(self, callback):
        """Exposes no parameters: the pattern and the arrangement are fixed at construction."""

    def to_string(self):
        return (f"PolarizedSphereEmitter[arrangement={self.arrangement}, c0={self.c0}, c={self.c}, "
                f"scale={self.scale}]")


def register() -> None:
    """Register ``vhr_polarized_sphere`` for the current variant."""
    cls = emitter_class()
    mi.register_emitter("vhr_polarized_sphere", lambda props: cls(props))
