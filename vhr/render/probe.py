"""Mirror-ball light probes (seed 5.2.1, "Synthetic Tracking Frames"; Debevec 1998).

The seed records the interview lighting with a mirror ball, converts it to lat-long and
projects that onto the 41 OLAT conditions to relight the static exemplar poses. Here the
ball is rendered in the simulated dome under a pattern with an orthographic camera, then
resampled to lat-long by splatting: each ball pixel reflects a cone of directions of
solid angle ``4 dA / r^2`` (the mirror-ball mapping has a constant Jacobian of 4 for an
orthographic view), so every pixel's radiance x solid angle is added to the lat-long cell
of its reflected direction and divided by that cell's solid angle. Energy is kept
exactly, and LEDs smaller than a lat-long cell are not lost by point sampling.
"""

from __future__ import annotations

import numpy as np

from vhr import backend
from vhr.errors import check
from vhr.render.envmap import latlong_directions
from vhr.stage.dome import Dome
from vhr.stage.patterns import Pattern


def render_mirror_ball(dome: Dome, pattern: Pattern, res: int = 256, radius: float = 0.05, spp: int = 64,
                       seed: int = 0) -> np.ndarray:
    """(res, res, 3) orthographic image of a mirror ball at the dome's centre, seen from +Z.

    Pixels outside the ball are zero. The LEDs are reached by the ball's specular
    reflection (a ``path`` integrator of depth 2), so they are visible in it.
    """
    mi = backend.init()
    check(int(res) >= 8, "render_mirror_ball()", "res", ">= 8", res)
    check(int(spp) >= 1, "render_mirror_ball()", "spp", ">= 1", spp)
    pattern.check_dome(dome)
    from vhr.render.scene import led_shape

    d: dict = {"type": "scene", "integrator": {"type": "path", "max_depth": 2, "hide_emitters": True}}
    ball = {"type": "sphere", "radius": float(radius), "bsdf": {"type": "conductor", "material": "none"}}
    d["ball"] = ball
    w = pattern.weights
    for i in np.flatnonzero(w.max(axis=1) > 0):
        d[f"led_{i:04d}"] = led_shape(dome, int(i), w[i] * dome.led_radiance)
    d["sensor"] = {
        "type": "orthographic",
        "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 1.0], target=[0, 0, 0], up=[0, 1, 0])
        @ mi.ScalarTransform4f().scale([radius, radius, 1.0]),
        "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)},
        "film": {"type": "hdrfilm", "width": int(res), "height": int(res), "rfilter": {"type": "box"},
                 "pixel_format": "rgb"},
    }
    scene = mi.load_dict(d)
    img = np.asarray(mi.render(scene, seed=seed, spp=spp))[..., :3].astype(np.float32)
    del scene
    return img


def ball_to_latlong(ball: np.ndarray, height: int = 64) -> np.ndarray:
    """(height, 2 height, 3) lat-long radiance from an orthographic mirror-ball image.

    The image is seen from +Z with +Y up: columns run towards world +X, rows towards -Y.
    """
    b = np.asarray(ball, dtype=np.float64)
    n = b.shape[0]
    check(b.ndim == 3 and b.shape[1] == n and b.shape[2] == 3, "ball_to_latlong()", "ball", "a square (N, N, 3) image", b.shape)
    c = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    # the camera at +Z looks at -Z with +Y up: image columns run towards world +X
    xs = c[None, :].repeat(n, 0)  # world x of the ball normal at each column
    ys = -c[:, None].repeat(n, 1)  # world y (rows go down)
    r2 = xs**2 + ys**2
    inside = r2 < 1.0
    nz = np.sqrt(np.clip(1.0 - r2, 0.0, 1.0))
    nrm = np.stack([xs, ys, nz], axis=-1)[inside]
    v = np.array([0.0, 0.0, 1.0])  # towards the camera
    refl = 2.0 * (nrm @ v)[:, None] * nrm - v  # reflected direction (towards the light)
    dA = (2.0 / n) ** 2  # pixel area in units of the ball radius
    dw = 4.0 * dA
    w = 2 * height
    u = (np.arctan2(refl[:, 0], -refl[:, 2]) / (2 * np.pi)) % 1.0
    vv = np.arccos(np.clip(refl[:, 1], -1.0, 1.0)) / np.pi
    col = np.minimum((u * w).astype(np.int64), w - 1)
    row = np.minimum((vv * height).astype(np.int64), height - 1)
    idx = row * w + col
    _, sa = latlong_directions(height)
    out = np.zeros((height * w, 3))
    for k in range(3):
        out[:, k] = np.bincount(idx, weights=b[inside][:, k] * dw, minlength=height * w)
    return (out.reshape(height, w, 3) / sa[..., None]).astype(np.float32)


def probe_weights(dome: Dome, pattern: Pattern, res: int = 256, spp: int = 64, height: int = 64,
                  seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Per-condition weights (C, 3) of a pattern measured through a mirror-ball probe, and the lat-long map."""
    from vhr.render.envmap import env_weights

    ll = ball_to_latlong(render_mirror_ball(dome, pattern, res=res, spp=spp, seed=seed), height=height)
    return env_weights(dome, ll), ll
