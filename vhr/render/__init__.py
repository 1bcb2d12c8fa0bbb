"""Rendering the simulated light stage with Mitsuba 3 (seed 5.2.1).

Scene assembly (:mod:`vhr.render.scene`), one-pass OLAT rendering and pattern renders
(:mod:`vhr.render.olat`), environment maps and their per-condition weights
(:mod:`vhr.render.envmap`), relighting (:mod:`vhr.render.relighting`), mirror-ball light
probes (:mod:`vhr.render.probe`), camera response (:mod:`vhr.render.response`) and the
stage validation (:mod:`vhr.render.validate`). Mitsuba loads on first use.
"""

from __future__ import annotations

# Imported eagerly (numpy only) so that the function, not the submodule of the same
# name, is what ``vhr.render.relighting`` refers to.
from vhr.render.relighting import relight as relight

_LAZY = {
    "render_olat": "vhr.render.olat",
    "render_patterns": "vhr.render.olat",
    "render_envmap": "vhr.render.olat",
    "render_alpha": "vhr.render.olat",
    "render_alpha_normals": "vhr.render.olat",
    "OLATSet": "vhr.render.olat",
    "env_weights": "vhr.render.envmap",
    "load_hdri": "vhr.render.envmap",
}

__all__ = sorted([*_LAZY, "relight"])


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'vhr.render' has no attribute {name!r}")
