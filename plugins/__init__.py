"""Mitsuba plugins written in Python, registered by :func:`vhr.plugins.register` after the
variant is set (``vhr.backend.init`` calls it)."""

from __future__ import annotations

_REGISTERED: set[str] = set()


def register() -> None:
    """Register every vhr plugin with Mitsuba for the current variant (idempotent)."""
    import mitsuba as mi

    key = mi.variant()
    if key in _REGISTERED:
        return
    from vhr.plugins.olat_integrator import register as register_olat

    register_olat()
    from vhr.plugins.polarized_sphere import register as register_polarized_sphere

    register_polarized_sphere()
    _REGISTERED.add(key)
