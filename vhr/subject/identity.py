"""Identity: MakeHuman macro targets (ethnicity x gender x age) and face targets from a seed.

MakeHuman targets are sparse per-vertex offsets on the base mesh (decimetres); they are
mapped into the template's vertex order (metres) and cached. Macro weights follow
MakeHuman's ``macro.json``: the weight of ``<ethnicity>-<gender>-<age>`` is the product of
the ethnicity share, the gender share (female 1 - g, male g) and the age share
(age 0.5 = young, 25 years; 1.0 = old, 90 years; this module keeps adults in [0.5, 1]).
Face modifiers are bipolar (``-1`` applies the ``decr`` side fully, ``+1`` the ``incr`` side)
or unipolar head shapes in [0, 1]; left and right eye modifiers share one weight.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from vhr.errors import check
from vhr.subject import assets
from vhr.subject.template import DM_TO_M, load_base, load_template

ETHNICITIES = ("african", "asian", "caucasian")

# name -> (folder, negative side file stem, positive side file stem)
BIPOLAR: dict[str, tuple[str, str, str]] = {}
for _stem in ("head-fat", "head-scale-depth", "head-scale-horiz", "head-scale-vert", "head-age"):
    BIPOLAR[_stem] = ("head", f"{_stem}-decr", f"{_stem}-incr")
for _stem in ("nose-scale-horiz", "nose-scale-vert", "nose-scale-depth", "nose-hump", "nose-width1",
              "nose-point-width", "nose-flaring", "nose-nostrils-width"):
    BIPOLAR[_stem] = ("nose", f"{_stem}-decr", f"{_stem}-incr")
BIPOLAR["nose-base"] = ("nose", "nose-base-down", "nose-base-up")
BIPOLAR["nose-point"] = ("nose", "nose-point-down", "nose-point-up")
BIPOLAR["nose-curve"] = ("nose", "nose-curve-concave", "nose-curve-convex")
for _stem in ("mouth-scale-horiz", "mouth-scale-vert", "mouth-lowerlip-volume", "mouth-upperlip-volume",
              "mouth-cupidsbow", "mouth-lowerlip-height", "mouth-upperlip-height"):
    BIPOLAR[_stem] = ("mouth", f"{_stem}-decr", f"{_stem}-incr")
BIPOLAR["mouth-angles"] = ("mouth", "mouth-angles-down", "mouth-angles-up")
for _stem in ("eye-scale", "eye-height2", "eye-bag"):
    BIPOLAR[_stem] = ("eyes", f"{{side}}-{_stem}-decr", f"{{side}}-{_stem}-incr")
BIPOLAR["eye-epicanthus"] = ("eyes", "{side}-eye-epicanthus-in", "{side}-eye-epicanthus-out")
BIPOLAR["eye-corner2"] = ("eyes", "{side}-eye-corner2-down", "{side}-eye-corner2-up")
for _stem in ("chin-width", "chin-height", "chin-prominent", "chin-bones", "chin-prognathism"):
    BIPOLAR[_stem] = ("chin", f"{_stem}-decr", f"{_stem}-incr")
HEAD_SHAPES = ("head-oval", "head-round", "head-square", "head-triangular", "head-diamond",
               "head-rectangular", "head-invertedtriangular")
FACE_MODIFIERS = tuple(BIPOLAR) + HEAD_SHAPES


@dataclass(frozen=True)
class Identity:
    """Identity parameters (all weights are MakeHuman modifier values).

    ethnicity: shares of ``african``, ``asian``, ``caucasian`` (>= 0, normalized to sum 1).
    gender: 0 female .. 1 male.  age: 0.5 (25 years) .. 1 (90 years).
    face: modifier name -> weight; bipolar ones in [-1, 1], head shapes in [0, 1].
    """

    ethnicity: dict = field(default_factory=lambda: {e: 1 / 3 for e in ETHNICITIES})
    gender: float = 0.5
    age: float = 0.5
    face: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        where = "Identity()"
        for k, w in self.ethnicity.items():
            check(k in ETHNICITIES, where, "ethnicity", f"names in {ETHNICITIES}", k)
            check(np.isfinite(w) and w >= 0, where, f"ethnicity[{k!r}]", ">= 0", w)
        tot = float(sum(self.ethnicity.values()))
        check(tot > 0, where, "ethnicity", "shares with a positive sum", self.ethnicity)
        object.__setattr__(self, "ethnicity", {e: float(self.ethnicity.get(e, 0.0)) / tot for e in ETHNICITIES})
        check(0.0 <= self.gender <= 1.0, where, "gender", "in [0, 1] (0 female, 1 male)", self.gender)
        check(0.5 <= self.age <= 1.0, where, "age", "in [0.5, 1] (25 to 90 years)", self.age)
        for k, w in self.face.items():
            check(k in FACE_MODIFIERS, where, "face", f"modifier names in {FACE_MODIFIERS}", k)
            lo = 0.0 if k in HEAD_SHAPES else -1.0
            check(lo <= w <= 1.0, where, f"face[{k!r}]", f"in [{lo:g}, 1]", w)

    @property
    def dominant_ethnicity(self) -> str:
        return max(self.ethnicity, key=self.ethnicity.get)

    @property
    def age_years(self) -> float:
        return 25.0 + (self.age - 0.5) / 0.5 * 65.0

    def to_dict(self) -> dict:
        return {"ethnicity": dict(self.ethnicity), "gender": self.gender, "age": self.age,
                "age_years": self.age_years, "face": dict(self.face)}

    @classmethod
    def from_dict(cls, d: dict) -> "Identity":
        return cls(dict(d["ethnicity"]), float(d["gender"]), float(d["age"]), dict(d.get("face", {})))


def random_identity(seed: int) -> Identity:
    """A plausible adult identity drawn from ``seed`` (numpy PCG64)."""
    rng = np.random.default_rng([int(seed), 3])
    eth = rng.dirichlet([0.35, 0.35, 0.35])
    gender = float(rng.choice([0.0, 1.0]) * 0.8 + rng.uniform(0.0, 0.2))
    age = float(rng.uniform(0.5, 0.78))
    face = {}
    for k in BIPOLAR:
        face[k] = float(np.clip(rng.normal(0.0, 0.3), -0.7, 0.7))
    shape = HEAD_SHAPES[int(rng.integers(len(HEAD_SHAPES)))]
    face[shape] = float(rng.uniform(0.2, 0.7))
    return Identity(dict(zip(ETHNICITIES, eth.tolist())), gender, age, face)


@functools.lru_cache(maxsize=1)
def _base_to_template() -> np.ndarray:
    t = load_template()
    lut = np.full(len(load_base().vertices), -1, np.int64)
    ok = t.base_ids >= 0
    lut[t.base_ids[ok]] = np.flatnonzero(ok)
    return lut


@functools.lru_cache(maxsize=1)
def eye_helper_ids() -> tuple[np.ndarray, np.ndarray]:
    """Base-mesh vertex ids of MakeHuman's left and right eye helpers (used for the pivots)."""
    b = load_base()
    return (np.unique(b.faces[b.groups == "helper-l-eye"]), np.unique(b.faces[b.groups == "helper-r-eye"]))


@functools.lru_cache(maxsize=2048)
def template_target(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A target in template order: (template ids, deltas (K,3) metres, eye ids (2,) arrays
    as base ids, eye deltas) — the last two give the eye helpers' motion for the pivots."""
    ids, d = assets.read_target(path)
    lut = _base_to_template()
    tid = lut[ids]
    ok = tid >= 0
    eyes = np.concatenate(eye_helper_ids())
    m = np.isin(ids, eyes)
    return tid[ok], d[ok] * DM_TO_M, ids[m], d[m] * DM_TO_M


def _macro_terms(ident: Identity) -> list[tuple[str, float]]:
    g = {"female": 1.0 - ident.gender, "male": ident.gender}
    t = (ident.age - 0.5) / 0.5
    a = {"young": 1.0 - t, "old": t}
    out = []
    for e, we in ident.ethnicity.items():
        for gn, wg in g.items():
            for an, wa in a.items():
                w = we * wg * wa
                if w > 1e-6:
                    out.append((f"macrodetails/{e}-{gn}-{an}.target.gz", w))
    return out


def _face_terms(ident: Identity) -> list[tuple[str, float]]:
    out = []
    for k, w in ident.face.items():
        if abs(w) < 1e-6:
            continue
        if k in HEAD_SHAPES:
            out.append((f"head/{k}.target.gz", w))
            continue
        folder, neg, pos = BIPOLAR[k]
        stem = pos if w > 0 else neg
        sides = ("l", "r") if "{side}" in stem else (None,)
        for s in sides:
            out.append((f"{folder}/{stem.format(side=s)}.target.gz", abs(w)))
    return out


def identity_terms(ident: Identity) -> list[tuple[str, float]]:
    """(target path relative to MakeHuman's targets folder, weight) pairs of an identity."""
    return _macro_terms(ident) + _face_terms(ident)


def apply_identity(ident: Identity) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The identity's neutral shape (before re-centring): (vertices (V,3) m, eye pivots (2,3) m,
    eye radius scale (2,))."""
    t = load_template()
    base = load_base()
    v = t.vertices.copy()
    el, er = eye_helper_ids()
    eye_ids = np.concatenate([el, er])
    eye_pos = (base.vertices[eye_ids] - t.centre_dm) * DM_TO_M
    eye_lut = {int(b): i for i, b in enumerate(eye_ids)}
    root = assets.targets_dir()
    for rel, w in identity_terms(ident):
        tid, d, eids, ed = template_target(str(root / rel))
        np.add.at(v, tid, w * d)
        if len(eids):
            eye_pos[[eye_lut[int(b)] for b in eids]] += w * ed
    from vhr.subject.template import fit_sphere

    piv, scale = [], []
    neutral = (base.vertices[eye_ids] - t.centre_dm) * DM_TO_M
    for k, sl in enumerate((slice(0, len(el)), slice(len(el), None))):
        c0, r0 = fit_sphere(neutral[sl])
        c, r = fit_sphere(eye_pos[sl])
        piv.append(t.eye_pivots[k] + (c - c0))
        scale.append(r / r0)
    return v, np.array(piv), np.array(scale)
