"""The HTML report of ``vhr meso evaluate``: error maps and texture-space renders side by side.

:func:`write_report` writes ``report.html`` and its PNGs under ``img/``: per shown test sample
the input texture, the ground truth, each method's map, its absolute error (0 to the 99th
percentile of the dark-is-deep baseline's error on the ``eval`` texels) and a shaded render
(:func:`shade`: the seed compares renders of the output displacement, 4.7), the pigment-only
mask, and the table of pooled metrics.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vhr.io.atomic import write_text
from vhr.io.images import write_png
from vhr.meso.emboss import normal_map

SHOWN = ("full", "no_sr", "single", "dark_is_deep", "darker_is_deeper")
COLUMNS = ("l1_mm", "l1_pigment_mm", "l1_medium_mm", "l1_high_mm", "angular_deg", "angular_pigment_deg")


def _colour(err: np.ndarray, vmax: float) -> np.ndarray:
    import cv2  # lazy, as everywhere in vhr.meso: keeps the package import light

    x = np.clip(np.nan_to_num(err) / max(vmax, 1e-9), 0, 1)
    return cv2.applyColorMap((x * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)[..., ::-1].copy()


def _disp_img(d: np.ndarray, lo: float, hi: float) -> np.ndarray:
    x = np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1)
    return np.rint(np.repeat(x[..., None], 3, 2) * 255).astype(np.uint8)


def shade(disp: np.ndarray, texel_mm: float, albedo: float = 0.7) -> np.ndarray:
    """A texture-space render: Lambertian shading of the displacement's normal map under a
    light from the upper left (30 degrees off the normal) plus 20 % ambient, (H, W, 3)."""
    n = normal_map(disp, texel_mm, encoded=False)
    ldir = np.array([-0.35, 0.35, 0.87])
    ldir /= np.linalg.norm(ldir)
    s = albedo * (0.2 + 0.8 * np.clip(n @ ldir, 0, 1))
    return np.repeat(s[..., None], 3, 2).astype(np.float32)


def write_report(out: Path, test: dict, preds: dict, per: dict, summary: dict, info: dict, n_show: int = 3) -> Path:
    """Error maps and renders side by side: ``out/report.html`` with PNGs under ``out/img``.

    test: the :func:`vhr.meso.dataset.load_split` dict scored; preds: method -> list of maps;
    per: method -> list of :func:`vhr.meso.metrics.metrics`; summary: method -> pooled metrics;
    info: shown as JSON at the top."""
    out = Path(out)
    img = out / "img"
    img.mkdir(parents=True, exist_ok=True)
    show = [m for m in SHOWN if m in preds]
    rows = []
    tm = test["mm_per_texel"]
    for i in range(min(n_show, len(test["name"]))):
        name = test["name"][i]
        gt = test["total"][i]
        ev = test["eval"][i]
        lo, hi = float(np.percentile(gt[ev], 1)), float(np.percentile(gt[ev], 99))
        vmax = float(np.percentile(per["dark_is_deep"][i]["err"][ev], 99)) if ev.any() else 0.1
        cells = [("texture (input)", f"{name}_tex.png"), ("ground truth", f"{name}_gt.png"),
                 ("render: ground truth", f"{name}_gt_shade.png")]
        write_png(img / f"{name}_tex.png", test["tex"][i] / max(float(np.percentile(test["tex"][i], 99)), 1e-6))
        write_png(img / f"{name}_gt.png", _disp_img(gt, lo, hi))
        write_png(img / f"{name}_gt_shade.png", shade(gt, tm))
        for m in show:
            p = preds[m][i]
            write_png(img / f"{name}_{m}.png", _disp_img(p, lo, hi))
            write_png(img / f"{name}_{m}_err.png", _colour(np.where(ev, per[m][i]["err"], 0), vmax))
            write_png(img / f"{name}_{m}_shade.png", shade(p, tm))
            cells += [(f"{m}", f"{name}_{m}.png"), (f"{m}: |error| (0..{vmax:.3f} mm)", f"{name}_{m}_err.png"),
                      (f"render: {m}", f"{name}_{m}_shade.png")]
        write_png(img / f"{name}_pigment.png", np.repeat(test["pigment"][i][..., None], 3, 2).astype(np.float32))
        cells.append(("pigment-only texels", f"{name}_pigment.png"))
        tds = "".join(f"<td><img src='img/{f}' width=192><br><small>{t}</small></td>" for t, f in cells)
        rows.append(f"<h3>{name}</h3><table><tr>{tds}</tr></table>")
    head = "".join(f"<th>{k}</th>" for k in ("method",) + COLUMNS)
    body = "".join("<tr><td>%s</td>%s</tr>" % (m, "".join(f"<td>{summary[m][k]:.4f}</td>" for k in COLUMNS))
                   for m in summary)
    html = (f"<html><head><meta charset='utf-8'><title>vhr meso evaluate</title></head><body>"
            f"<h1>Mesoscopic detail: held-out identities</h1><pre>{json.dumps(info, indent=1)}</pre>"
            f"<table border=1 cellpadding=3><tr>{head}</tr>{body}</table>{''.join(rows)}</body></html>")
    write_text(out / "report.html", html)
    return out / "report.html"


__all__ = ["shade", "write_report"]
