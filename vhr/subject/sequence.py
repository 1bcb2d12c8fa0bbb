"""Performance sequences: expression weights, rigid head motion and gaze, smooth in time.

Two kinds:

- :func:`make_sequence` (random): every channel is a sum of a few random sinusoids
  (periods 1.5-6 s) with a smooth envelope, so it is C-infinity in time and the frame rate
  only samples it. Rotation angles stay within +-``max_rotation_deg`` (30 by default: the
  seed skips flows beyond 20 degrees of relative rotation, so sequences exercise that),
  translations within +-2 cm, gaze within +-20 degrees; expression weights are clipped
  smoothly into [0, 1]. A few seconds of it at 24 fps move little, so it suits videos
  (:mod:`vhr.relight.capture`) more than short reconstruction benchmarks.
- :func:`make_named_sequence` (scripted, :data:`SEQUENCES`): a choreographed performance
  over normalized time ``u`` in [0, 1] that lasts ``duration_s`` whatever the frame count,
  so ``frames`` only sets the sampling (about 12 frames for ``vhr recon evaluate-sequence
  --fast``, 40 by default) and every frame count sees the whole performance: the head
  sweeps through yaw/pitch/roll sinusoids (whole cycles, so the span is sampled at any
  count: at least 20 degrees of relative rotation and 5 cm of translation between some two
  frames for every preset), the mouth opens wide (``jawOpen`` 1), smiles, brows rise,
  the lips pucker, the eyes blink (``eyeBlink*`` 1) and the gaze moves between fixations.
  Expression events are Gaussian bumps whose centres are placed on sample times, so their
  peaks are sampled at any frame count; gaze changes are smooth tanh steps. Every channel
  is a smooth function of ``u`` with no noise (the seed's final phase, 3.3.5, removes
  "sizzling", so the ground truth must have none): second differences shrink as
  ``1/frames**2``. The seed only adds small variations (event times +- ``jitter``, extra
  head motion of ``variation`` times the amplitudes, fixation offsets, the sweep's
  direction and phase). :func:`motion_summary` measures what a sequence covers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from vhr.errors import check
from vhr.subject.subject import Subject, make

# expression channels of a sequence: (name, peak weight); pairs move together
CHANNELS = (("jawOpen", 0.6), ("mouthSmileLeft", 0.8), ("mouthSmileRight", 0.8), ("browInnerUp", 0.8),
            ("browOuterUpLeft", 0.7), ("browOuterUpRight", 0.7), ("eyeSquintLeft", 0.6),
            ("eyeSquintRight", 0.6), ("mouthPucker", 0.6), ("eyeBlinkLeft", 1.0), ("eyeBlinkRight", 1.0))
_TIED = {"mouthSmileRight": "mouthSmileLeft", "browOuterUpRight": "browOuterUpLeft",
         "eyeSquintRight": "eyeSquintLeft", "eyeBlinkRight": "eyeBlinkLeft"}


def rotation_matrix(angles_deg) -> np.ndarray:
    """R = Ry(yaw) Rx(pitch) Rz(roll) from (yaw, pitch, roll) degrees."""
    y, p, r = np.radians(np.asarray(angles_deg, np.float64))
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return ry @ rx @ rz


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame of a performance.

    index, time (s); rotation (3, 3) and translation (3,) m: the rigid head pose
    x' = R x + t about the eye midpoint; angles_deg (3,) yaw/pitch/roll; expression:
    {name: weight}; gaze: (2, 2) yaw/pitch degrees per eye (head frame).
    """

    index: int
    time: float
    rotation: np.ndarray
    translation: np.ndarray
    angles_deg: np.ndarray
    expression: dict
    gaze: np.ndarray

    def subject(self, seed: int, texture_res: int = 512) -> Subject:
        """The posed subject of this frame."""
        s = make(seed, self.expression, texture_res, gaze=self.gaze)
        return s.transformed(self.rotation, self.translation)

    def geometry(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Posed (vertices (V, 3), eye pivots (2, 3), eye radii (2,)) without textures."""
        from vhr.subject.subject import geometry

        v, piv, r = geometry(seed, self.expression, self.gaze)
        return v @ self.rotation.T + self.translation, piv @ self.rotation.T + self.translation, r

    def to_dict(self) -> dict:
        return {"index": self.index, "time": self.time, "rotation": self.rotation.tolist(),
                "translation_m": self.translation.tolist(), "angles_deg": self.angles_deg.tolist(),
                "expression": dict(self.expression), "gaze_yaw_pitch_deg": self.gaze.tolist()}


def _smooth_channel(rng, t: np.ndarray, n_waves: int = 3) -> np.ndarray:
    """A smooth signal in about [-1, 1]."""
    out = np.zeros_like(t)
    for _ in range(n_waves):
        period = rng.uniform(1.5, 6.0)
        out += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi))
    return np.tanh(out / max(np.sqrt(n_waves) * 0.6, 1e-9))


def make_sequence(seed: int, frames: int, fps: float = 24.0, max_rotation_deg: float = 30.0) -> list[Frame]:
    """``frames`` frames at ``fps`` of a seeded performance (see the module docstring)."""
    where = "vhr.subject.make_sequence()"
    check(isinstance(seed, (int, np.integer)) and seed >= 0, where, "seed", "an int >= 0", seed)
    check(isinstance(frames, (int, np.integer)) and frames >= 1, where, "frames", "an int >= 1", frames)
    check(np.isfinite(fps) and fps > 0, where, "fps", "> 0", fps)
    check(0 <= max_rotation_deg <= 45, where, "max_rotation_deg", "in [0, 45]", max_rotation_deg)
    rng = np.random.default_rng([int(seed), 17])
    t = np.arange(int(frames)) / float(fps)
    ang = np.stack([_smooth_channel(rng, t) for _ in range(3)], 1) * [max_rotation_deg, 0.5 * max_rotation_deg,
                                                                      0.3 * max_rotation_deg]
    trans = np.stack([_smooth_channel(rng, t) for _ in range(3)], 1) * 0.02
    gaze = np.stack([_smooth_channel(rng, t) for _ in range(2)], 1) * [20.0, 12.0]
    weights = {}
    for name, peak in CHANNELS:
        if name in _TIED:
            weights[name] = weights[_TIED[name]]
            continue
        c = _smooth_channel(rng, t)
        if name.startswith("eyeBlink"):
            w = np.clip((c - 0.75) / 0.25, 0, 1)      # brief closures
        else:
            w = 0.5 * (1 + c) * peak
        weights[name] = np.clip(w, 0.0, 1.0)
    out = []
    for i in range(int(frames)):
        ex = {k: round(float(v[i]), 6) for k, v in weights.items() if v[i] > 1e-6}
        g = np.array([gaze[i], gaze[i]])
        out.append(Frame(i, float(t[i]), rotation_matrix(ang[i]), trans[i].copy(), ang[i].copy(), ex, g))
    return out


# -- named (scripted) sequences ---------------------------------------------------------------

@dataclass(frozen=True)
class SequenceSettings:
    """A scripted performance (:func:`make_named_sequence`); times ``u`` are in [0, 1].

    description: one line for ``--help``; duration_s: its length in seconds (frame ``i`` of
    ``N`` is at ``duration_s * i / (N - 1)``); head_deg: yaw, pitch, roll amplitudes
    (degrees) of sinusoids with head_cycles whole cycles over the sequence; translation_m /
    translation_cycles: the same for x, y, z (m); mouth: (u, jawOpen peak) of each mouth
    opening, mouth_width their Gaussian sigma in u (brows rise with openings of peak >=
    0.9, a surprised face); smiles, puckers: (u, peak) events of width expression_width;
    blinks: the u of each blink (both eyes, peak 1), blink_width their sigma; gaze:
    fixations (u, yaw, pitch) in degrees (head frame, both eyes), changing by tanh steps
    of half-width gaze_width; jitter: seeded shift of every event (u); variation: seeded
    extra head motion (a second harmonic) as a fraction of the amplitudes.
    """

    description: str
    duration_s: float = 8.0
    head_deg: tuple[float, float, float] = (16.0, 8.0, 4.0)
    head_cycles: tuple[float, float, float] = (1.0, 1.5, 1.0)
    translation_m: tuple[float, float, float] = (0.035, 0.012, 0.018)
    translation_cycles: tuple[float, float, float] = (1.0, 1.5, 1.0)
    mouth: tuple[tuple[float, float], ...] = ((0.5, 1.0),)
    mouth_width: float = 0.06
    smiles: tuple[tuple[float, float], ...] = ((0.2, 0.85),)
    puckers: tuple[tuple[float, float], ...] = ((0.8, 0.7),)
    expression_width: float = 0.07
    blinks: tuple[float, ...] = (0.32, 0.68, 0.93)
    blink_width: float = 0.02
    gaze: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0), (0.25, 15.0, 4.0), (0.55, -15.0, -6.0),
                                                    (0.8, 6.0, 10.0))
    gaze_width: float = 0.035
    jitter: float = 0.025
    variation: float = 0.12

    def to_dict(self) -> dict:
        return asdict(self)


#: The named sequences of ``vhr recon capture-sequence --sequence NAME``.
SEQUENCES: dict[str, SequenceSettings] = {
    "default": SequenceSettings(
        "the head turns +-16 deg, nods and moves about 7 cm, smiles, opens the mouth wide (jawOpen 1) with raised "
        "brows, puckers, blinks three times, looks around"),
    "talk": SequenceSettings(
        "talking: seven mouth openings (one wide), a smile, blinks and glances, the head turns +-14 deg and moves "
        "about 6 cm", head_deg=(14.0, 7.0, 4.0), head_cycles=(1.0, 2.0, 1.0),
        translation_m=(0.03, 0.012, 0.015), translation_cycles=(1.0, 2.0, 1.0),
        mouth=((0.1, 0.5), (0.24, 0.7), (0.38, 1.0), (0.52, 0.55), (0.64, 0.8), (0.78, 0.5), (0.9, 0.7)),
        mouth_width=0.035, smiles=((0.45, 0.7),), puckers=((0.7, 0.5),), blinks=(0.17, 0.58, 0.85),
        gaze=((0.0, 0.0, 0.0), (0.3, -12.0, 3.0), (0.5, 10.0, -3.0), (0.75, 0.0, 6.0))),
    "extreme": SequenceSettings(
        "the head turns +-25 deg (beyond the seed's 20 deg flow limit) and moves about 11 cm, opens the mouth wide "
        "twice, blinks, gaze +-25 deg", head_deg=(25.0, 12.0, 6.0),
        translation_m=(0.05, 0.02, 0.025), mouth=((0.3, 1.0), (0.72, 1.0)), smiles=((0.12, 0.9),),
        puckers=((0.52, 0.9),), blinks=(0.2, 0.45, 0.88),
        gaze=((0.0, 0.0, 0.0), (0.2, 25.0, 5.0), (0.45, -25.0, -10.0), (0.7, 10.0, 15.0), (0.9, -5.0, 0.0))),
}


def sequence_settings(sequence: str | SequenceSettings, where: str = "vhr.subject.sequence_settings()"
                      ) -> SequenceSettings:
    """The settings of a named sequence (or ``sequence`` itself if it is settings)."""
    if isinstance(sequence, SequenceSettings):
        return sequence
    check(isinstance(sequence, str) and sequence in SEQUENCES, where, "sequence",
          f"one of {', '.join(SEQUENCES)}", sequence)
    return SEQUENCES[sequence]


def _bump(u: np.ndarray, centre: float, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * ((u - centre) / sigma) ** 2)


def _soft_or(parts: list[np.ndarray], like: np.ndarray) -> np.ndarray:
    """1 - prod(1 - w): overlapping events never exceed 1, smoothly (each w in [0, 1])."""
    keep = np.ones_like(like)
    for w in parts:
        keep = keep * (1.0 - np.clip(w, 0.0, 1.0))
    return 1.0 - keep


def make_named_sequence(seed: int, sequence: str | SequenceSettings = "default", frames: int = 40) -> list[Frame]:
    """``frames`` frames of the scripted performance ``sequence`` (a name in
    :data:`SEQUENCES` or :class:`SequenceSettings`) by subject ``seed`` (module docstring):
    frame ``i`` at ``u = i / (frames - 1)``, time ``u * duration_s``.

    Every preset spans >= 20 degrees of relative head rotation and >= 5 cm of translation
    between some two frames, a sampled jawOpen of its widest opening (1 for every preset),
    sampled blinks of weight 1 and gaze changes, from 8 frames on (12 and 40 are tested).
    """
    where = "vhr.subject.make_named_sequence()"
    check(isinstance(seed, (int, np.integer)) and seed >= 0, where, "seed", "an int >= 0", seed)
    check(isinstance(frames, (int, np.integer)) and frames >= 1, where, "frames", "an int >= 1", frames)
    cfg = sequence_settings(sequence, where)
    n = int(frames)
    u = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    rng = np.random.default_rng([int(seed), 23])

    def snap(c):  # an event's centre on the nearest sample, so its peak is sampled
        c = float(np.clip(c + rng.uniform(-cfg.jitter, cfg.jitter), 0.0, 1.0))
        return round(c * (n - 1)) / (n - 1) if n > 1 else 0.0

    def sweep(amplitudes, cycles):
        out = []
        for a, c in zip(amplitudes, cycles):
            sign, ph, ph2 = rng.choice((-1.0, 1.0)), rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * np.pi)
            out.append(a * (sign * np.sin(2 * np.pi * c * u + ph) + cfg.variation * np.sin(4 * np.pi * u + ph2)))
        return np.stack(out, 1)

    ang = sweep(cfg.head_deg, cfg.head_cycles)
    trans = sweep(cfg.translation_m, cfg.translation_cycles)
    w_e = cfg.expression_width
    jaw, brows = [], []
    for c, peak in cfg.mouth:
        b = peak * _bump(u, snap(c), cfg.mouth_width)
        jaw.append(b)
        if peak >= 0.9:
            brows.append(b * 0.85)
    smile = [p * _bump(u, snap(c), w_e) for c, p in cfg.smiles]
    pucker = [p * _bump(u, snap(c), w_e) for c, p in cfg.puckers]
    blink = [_bump(u, snap(c), cfg.blink_width) for c in cfg.blinks]
    z = np.zeros_like(u)
    sm = _soft_or(smile, z)
    weights = {"jawOpen": _soft_or(jaw, z), "browInnerUp": _soft_or(brows, z), "mouthSmileLeft": sm,
               "cheekSquintLeft": 0.55 * sm, "eyeSquintLeft": 0.3 * sm, "mouthPucker": _soft_or(pucker, z),
               "mouthFunnel": 0.35 * _soft_or(pucker, z), "eyeBlinkLeft": _soft_or(blink, z)}
    weights["browOuterUpLeft"] = 0.9 * weights["browInnerUp"]
    for a, b in (("mouthSmileRight", "mouthSmileLeft"), ("cheekSquintRight", "cheekSquintLeft"),
                 ("eyeSquintRight", "eyeSquintLeft"), ("browOuterUpRight", "browOuterUpLeft"),
                 ("eyeBlinkRight", "eyeBlinkLeft")):
        weights[a] = weights[b]
    fix = [(c if k == 0 else float(np.clip(c + rng.uniform(-cfg.jitter, cfg.jitter), 0, 1)),
            y + rng.uniform(-2.0, 2.0), p + rng.uniform(-2.0, 2.0)) for k, (c, y, p) in enumerate(cfg.gaze)]
    gaze = np.tile(np.array(fix[0][1:], np.float64), (n, 1))
    for (_, y0, p0), (c, y1, p1) in zip(fix[:-1], fix[1:]):
        step = 0.5 * (1.0 + np.tanh((u - c) / cfg.gaze_width))
        gaze += step[:, None] * np.array([y1 - y0, p1 - p0])
    out = []
    for i in range(n):
        ex = {k: round(float(v[i]), 6) for k, v in weights.items() if v[i] > 1e-6}
        out.append(Frame(i, float(u[i] * cfg.duration_s), rotation_matrix(ang[i]), trans[i].copy(), ang[i].copy(),
                         ex, np.array([gaze[i], gaze[i]])))
    return out


def motion_summary(frames: list[Frame]) -> dict:
    """What a sequence covers: rotation_deg (the largest relative rotation between two
    frames), translation_m (the largest distance between two frames' translations),
    jaw_open (max jawOpen), blink (max of the lesser eye's eyeBlink), blinks (frames with
    both eyes >= 0.9 closed, counting runs once), gaze_deg (the largest gaze change between
    two frames, degrees of yaw/pitch), duration_s."""
    R = np.array([f.rotation for f in frames])
    tr = np.einsum("iab,jab->ij", R, R)
    rot = float(np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))).max())
    t = np.array([f.translation for f in frames])
    g = np.array([f.gaze[0] for f in frames])
    blink = np.array([min(f.expression.get("eyeBlinkLeft", 0.0), f.expression.get("eyeBlinkRight", 0.0))
                      for f in frames])
    closed = blink >= 0.9
    runs = int(closed[0]) + int(np.sum(closed[1:] & ~closed[:-1])) if len(closed) else 0
    return {"rotation_deg": rot, "translation_m": float(np.linalg.norm(t[:, None] - t[None], axis=-1).max()),
            "jaw_open": float(max(f.expression.get("jawOpen", 0.0) for f in frames)),
            "blink": float(blink.max()), "blinks": runs,
            "gaze_deg": float(np.linalg.norm(g[:, None] - g[None], axis=-1).max()),
            "duration_s": float(frames[-1].time - frames[0].time)}
