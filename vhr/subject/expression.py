"""Expressions: the 52 ARKit-named blendshapes (faceunits01) and MakeHuman's expression units.

An expression is a dict ``name -> weight in [0, 1]``. ARKit names are used as they are
(``jawOpen``, ``mouthSmileLeft``, ...); MakeHuman's 34 expression units take the prefix
``mh:`` (``mh:mouth-open``) and are mixed from their african / asian / caucasian versions by
the subject's ethnicity shares. Named presets (:data:`PRESETS`) expand to such dicts.
The ``eyeLook*`` shapes move the eyelids only: gaze itself rotates the rigid eyeballs
(:mod:`vhr.subject.eyes`).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

import numpy as np

from vhr.errors import check
from vhr.subject import assets
from vhr.subject.identity import Identity, template_target

ARKIT = (
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "eyeBlinkLeft", "eyeBlinkRight",
    "eyeLookDownLeft", "eyeLookDownRight", "eyeLookInLeft", "eyeLookInRight", "eyeLookOutLeft",
    "eyeLookOutRight", "eyeLookUpLeft", "eyeLookUpRight", "eyeSquintLeft", "eyeSquintRight",
    "eyeWideLeft", "eyeWideRight", "jawForward", "jawLeft", "jawOpen", "jawRight", "mouthClose",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthFrownLeft", "mouthFrownRight", "mouthFunnel",
    "mouthLeft", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthPressLeft", "mouthPressRight",
    "mouthPucker", "mouthRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower",
    "mouthShrugUpper", "mouthSmileLeft", "mouthSmileRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthUpperUpLeft", "mouthUpperUpRight", "noseSneerLeft", "noseSneerRight", "tongueOut")

MH_UNITS = (
    "eye-left-closure", "eye-left-opened-up", "eye-left-slit", "eye-right-closure",
    "eye-right-opened-up", "eye-right-slit", "eyebrows-left-down", "eyebrows-left-extern-up",
    "eyebrows-left-inner-up", "eyebrows-left-up", "eyebrows-right-down", "eyebrows-right-extern-up",
    "eyebrows-right-inner-up", "eyebrows-right-up", "mouth-compression", "mouth-corner-puller",
    "mouth-depression-retraction", "mouth-depression", "mouth-elevation", "mouth-eversion",
    "mouth-open", "mouth-parling", "mouth-part-later", "mouth-protusion", "mouth-pursing",
    "mouth-retraction", "mouth-upward-retraction", "neck-platysma", "nose-compression",
    "nose-depression", "nose-left-dilatation", "nose-left-elevation", "nose-right-dilatation",
    "nose-right-elevation")

NAMES = ARKIT + tuple(f"mh:{u}" for u in MH_UNITS)

PRESETS: dict[str, dict[str, float]] = {
    "neutral": {},
    "smile": {"mouthSmileLeft": 0.85, "mouthSmileRight": 0.85, "cheekSquintLeft": 0.5,
              "cheekSquintRight": 0.5, "eyeSquintLeft": 0.25, "eyeSquintRight": 0.25},
    "jaw-open": {"jawOpen": 0.75},
    "brow-raise": {"browInnerUp": 0.9, "browOuterUpLeft": 0.85, "browOuterUpRight": 0.85,
                   "eyeWideLeft": 0.3, "eyeWideRight": 0.3},
    "squint": {"eyeSquintLeft": 0.9, "eyeSquintRight": 0.9, "cheekSquintLeft": 0.6,
               "cheekSquintRight": 0.6, "browDownLeft": 0.3, "browDownRight": 0.3},
    "pucker": {"mouthPucker": 0.9, "mouthFunnel": 0.3},
    "frown": {"browDownLeft": 0.8, "browDownRight": 0.8, "mouthFrownLeft": 0.7,
              "mouthFrownRight": 0.7, "noseSneerLeft": 0.3, "noseSneerRight": 0.3},
    "surprise": {"browInnerUp": 0.8, "browOuterUpLeft": 0.8, "browOuterUpRight": 0.8,
                 "eyeWideLeft": 0.6, "eyeWideRight": 0.6, "jawOpen": 0.45},
    "blink": {"eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0},
    "mh-open": {"mh:mouth-open": 0.8},
}


def resolve(expression: str | Mapping[str, float], where: str = "vhr.subject.make()") -> dict[str, float]:
    """A preset name or a weight dict -> a validated ``{name: weight}`` dict (zeros dropped)."""
    if isinstance(expression, str):
        check(expression in PRESETS, where, "expression", f"a preset in {tuple(PRESETS)} or a dict of weights",
              expression)
        return dict(PRESETS[expression])
    check(isinstance(expression, Mapping), where, "expression", "a preset name or a dict of weights",
          type(expression).__name__)
    out = {}
    for k, w in expression.items():
        check(k in NAMES, where, "expression", f"ARKit names ({ARKIT[0]}, ...) or 'mh:<unit>' names", k)
        check(isinstance(w, (int, float, np.floating)) and 0.0 <= float(w) <= 1.0, where,
              f"expression[{k!r}]", "a weight in [0, 1]", w)
        if float(w) > 0:
            out[k] = float(w)
    return out


@functools.lru_cache(maxsize=1)
def _root():
    return assets.faceunits_dir(), assets.targets_dir() / "expression" / "units"


def expression_terms(weights: Mapping[str, float], identity: Identity) -> list[tuple[str, float]]:
    """(target file, weight) pairs of an expression for this identity's ethnicity mix."""
    fu, units = _root()
    out = []
    for k, w in weights.items():
        if k.startswith("mh:"):
            for e, s in identity.ethnicity.items():
                if s > 1e-6:
                    out.append((str(units / e / f"{k[3:]}.target.gz"), w * s))
        else:
            out.append((str(fu / f"{k}.target"), w))
    return out


def expression_offsets(weights: Mapping[str, float], identity: Identity, n_vertices: int) -> np.ndarray:
    """Per-vertex offsets (V, 3) in metres of an expression (template order)."""
    d = np.zeros((n_vertices, 3))
    for path, w in expression_terms(weights, identity):
        tid, delta, _, _ = template_target(path)
        np.add.at(d, tid, w * delta)
    return d
