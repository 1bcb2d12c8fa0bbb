"""Figures of docs/digital_human.md: ``python -m vhr.commands.figures --out docs/img``.

Writes subject_flat.png / subject_olat.png (3 identities x 3 expressions under the stage's
flat light and one OLAT condition), subject_textures.png (albedo, displacement bands,
normal map), subject_displacement_hist.png (seed fig. 4.2) and subject_dlib.png.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from vhr.io.images import to_srgb8, write_png


def _tonemap(img: np.ndarray, scale: float | None = None) -> np.ndarray:
    """8-bit sRGB of a linear image, exposed so its 99.5th percentile is white."""
    s = scale if scale is not None else 1.0 / max(float(np.percentile(img, 99.5)), 1e-8)
    return to_srgb8(img, exposure=s)


def render_grid(out: Path, seeds=(0, 3, 7), expressions=("neutral", "smile", "brow-raise"), res: int = 256,
                spp: int = 32, olat_condition: int = 5, tile: int = 200) -> dict:
    """Render the identity x expression grids (flat and OLAT); returns timing info."""
    import time

    import cv2

    from vhr.render import render_patterns
    from vhr.stage import patterns
    from vhr.stage.presets import load_stage
    from vhr.subject.landmarks import frontal_camera
    from vhr.subject.subject import make

    dome = load_stage("ndt-931")
    pats = [patterns.flat(dome), patterns.olat(dome, olat_condition)]
    rows_f, rows_o = [], []
    t0 = time.time()
    for seed in seeds:
        rf, ro = [], []
        for ex in expressions:
            s = make(seed, ex, 1024)
            cam = frontal_camera(s, res, distance=1.0)
            img = render_patterns(s.render_parts(), dome, cam, pats, spp=spp)
            rf.append(cv2.resize(img[0], (tile, tile), interpolation=cv2.INTER_AREA))
            ro.append(cv2.resize(img[1], (tile, tile), interpolation=cv2.INTER_AREA))
        rows_f.append(np.hstack(rf))
        rows_o.append(np.hstack(ro))
    flat, olat = np.vstack(rows_f), np.vstack(rows_o)
    write_png(out / "subject_flat.png", _tonemap(flat))
    write_png(out / "subject_olat.png", _tonemap(olat))
    return {"seconds": time.time() - t0, "olat_direction": dome.condition_directions[olat_condition].tolist()}


def texture_panel(out: Path, seed: int = 3, expression: str = "smile", res: int = 1024) -> None:
    import cv2

    from vhr.subject.skin import normal_map
    from vhr.subject.subject import make

    s = make(seed, expression, res)
    sk = s.skin

    def gray(d, lo=None, hi=None):
        m = sk.mask
        lo = np.percentile(d[m], 0.5) if lo is None else lo
        hi = np.percentile(d[m], 99.5) if hi is None else hi
        g = (np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1) * 255).astype(np.uint8)
        return np.repeat(g[..., None], 3, -1)

    tiles = [_tonemap(sk.albedo, 1.0), gray(sk.displacement_medium_mm), gray(sk.displacement_high_mm),
             (normal_map(sk.displacement_mm) * 255).astype(np.uint8)]
    tiles = [cv2.resize(t, (256, 256), interpolation=cv2.INTER_AREA) for t in tiles]
    write_png(out / "subject_textures.png", np.hstack(tiles))


def displacement_histogram(out: Path, seed: int = 3, expression: str = "brow-raise", res: int = 1024) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vhr.subject.subject import make

    s = make(seed, expression, res)
    m = s.skin.mask
    med, high = s.displacement_medium_mm[m], s.displacement_high_mm[m]
    bins = np.linspace(min(med.min(), high.min()), max(med.max(), high.max()), 121)
    fig, ax = plt.subplots(figsize=(5.0, 3.0), dpi=100)
    ax.hist(med, bins=bins, alpha=0.6, label="medium frequency", log=True)
    ax.hist(high, bins=bins, alpha=0.6, label="high frequency", log=True)
    ax.set_xlabel("displacement (mm)")
    ax.set_ylabel("texel count (log)")
    ax.set_title(f"seed {seed}, {expression}, {res}x{res} (cf. seed fig. 4.2)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    from vhr.io.atomic import atomic_path

    with atomic_path(out / "subject_displacement_hist.png") as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    p = lambda x: np.percentile(x, [1, 99])  # noqa: E731
    return {"medium_p1_p99_mm": p(med).tolist(), "high_p1_p99_mm": p(high).tolist(),
            "medium_std_mm": float(med.std()), "high_std_mm": float(high.std())}


def dlib_figure(out: Path, seed: int = 3, res: int = 384) -> dict:
    import cv2

    from vhr.render.landmark_ids import evaluate_detector
    from vhr.subject.subject import make

    r = evaluate_detector(make(seed, "neutral", 1024), res=res, spp=32)
    im = _tonemap(r["image"]).copy()
    for p in r["truth"]:
        cv2.circle(im, (int(round(p[0])), int(round(p[1]))), 2, (255, 40, 40), -1)
    if r["points"] is not None:
        for p in r["points"]:
            cv2.circle(im, (int(round(p[0])), int(round(p[1]))), 2, (40, 255, 40), -1)
    write_png(out / "subject_dlib.png", im)
    return {"inner": r["inner"], "jaw": r["jaw"]}


def main(argv=None) -> int:  # pragma: no cover - a docs script
    ap = argparse.ArgumentParser(prog="python -m vhr.commands.figures")
    ap.add_argument("--out", default="docs/img")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=64)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    print("histogram", displacement_histogram(out))
    texture_panel(out)
    print("dlib", dlib_figure(out))
    print("grid", render_grid(out, res=a.res, spp=a.spp))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
