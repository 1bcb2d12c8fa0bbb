"""Performance sequences: expression weights, rigid head motion and gaze, smooth in time.

Every channel is a sum of a few random sinusoids (periods 1.5-6 s) with a smooth
envelope, so it is C-infinity in time and the frame rate only samples it. Rotation angles
stay within +-``max_rotation_deg`` (30 by default: the seed skips flows beyond 20 degrees
of relative rotation, so sequences exercise that), translations within +-2 cm, gaze
within +-20 degrees; expression weights are clipped smoothly into [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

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
