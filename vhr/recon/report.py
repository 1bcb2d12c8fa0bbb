"""The HTML page of ``vhr recon evaluate``: per frame, each stage's error on the visible face.

For every frame the page shows the per-vertex geometric error (distance to the true
surface) and correspondence error (``|x_i - x_i^gt|``) of each stage (landmarks, warped,
refined, and the baseline: baseline-ls, or baseline-nf for the normal fit) as front-view
maps of the ground-truth face (Gouraud-shaded, 0-5 mm), next to the table of the
evaluation. The data come from each frame's ``recon.npz``
(:func:`vhr.recon.evaluate.write_stages`); matplotlib draws them.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

VMAX_MM = 5.0


def error_figure(path: Path, data, title: str, vmax_mm: float = VMAX_MM) -> Path:
    """Save the error maps of one frame (``data``: a loaded ``recon.npz``) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.tri import Triangulation

    from vhr.io.atomic import atomic_path

    gt = np.asarray(data["ground_truth"]) * 1e3
    ids = np.asarray(data["face_ids"])
    faces = np.asarray(data["faces"])
    stages = [k[len("err_"):] for k in data.files if k.startswith("err_")]
    pos = np.full(len(gt), -1)
    pos[ids] = np.arange(len(ids))
    tri = faces[(pos[faces] >= 0).all(1)]
    t = Triangulation(gt[ids, 0], gt[ids, 1], pos[tri])
    fig, axes = plt.subplots(2, len(stages), figsize=(2.6 * len(stages) + 0.8, 5.6), dpi=90, squeeze=False)
    im = None
    for j, st in enumerate(stages):
        for i, (key, name) in enumerate((("err", "surface"), ("corr", "correspondence"))):
            v = np.asarray(data[f"{key}_{st}"], np.float64)
            ax = axes[i, j]
            im = ax.tripcolor(t, v, shading="gouraud", cmap="magma", vmin=0.0, vmax=vmax_mm)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{st}: {name}\nmedian {np.median(v):.2f} mm", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.colorbar(im, ax=axes, shrink=0.8, label="mm")
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return path


def write_report(out_dir: str | Path, results: dict) -> Path:
    """``<out>/report.html`` (and ``<out>/img/*.png``) from ``results`` (:func:`vhr.recon.evaluate.run`)."""
    from vhr.io.atomic import write_text

    out = Path(out_dir)
    img = out / "img"
    img.mkdir(parents=True, exist_ok=True)
    s = results["summary"]
    W = s["config"]["width"]
    rows, figs = [], []
    for fr in results["frames"]:
        name = f"seed{fr['seed']}-{fr['expression']}-{W}"
        for st, sc in fr["scores"].items():
            rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in (
                f"seed {fr['seed']} {fr['expression']}", st, f"{sc['face_median']:.3f}", f"{sc['face_p90']:.3f}",
                f"{sc['face_corr']:.3f}", f"{sc['back_median']:.3f}", f"{sc['back_corr']:.3f}")) + "</tr>")
        npz = out / name / "recon.npz"
        if npz.is_file():
            with np.load(npz) as d:
                error_figure(img / f"{name}.png", d, f"seed {fr['seed']} {fr['expression']} "
                             f"({fr['seconds']:.0f} s, landmarks {fr['landmark_source']})")
            figs.append(f"<h3>{html.escape(name)}</h3><img src='img/{html.escape(name)}.png'>")
    head = "".join(f"<th>{h}</th>" for h in ("frame", "stage", "face median", "face p90", "face corr",
                                             "back median", "back corr"))
    last = (f"median_err_mm={s['median_err_mm']:.3f} p90_err_mm={s['p90_err_mm']:.3f} "
            f"corr_err_mm={s['corr_err_mm']:.3f} landmark_only_mm={s['landmark_only_mm']:.3f} "
            f"seconds={s['seconds']:.1f}")
    page = ("<html><head><meta charset='utf-8'><title>vhr recon evaluate</title></head><body>"
            "<h1>Template warping (seed ch. 3): errors against the simulator's ground truth</h1>"
            f"<p><code>{html.escape(last)}</code> (final stage: {html.escape(s['final_stage'])})</p>"
            f"<table border=1 cellpadding=3><tr>{head}</tr>{''.join(rows)}</table>"
            "<p>Millimetres. Face: skin vertices seen by two or more cameras, in front of the ears; "
            "back: skin seen by none. Maps: the ground-truth face from the front, colour 0 to "
            f"{VMAX_MM:g} mm.</p>{''.join(figs)}"
            f"<h2>Settings</h2><pre>{html.escape(json.dumps(s, indent=1))}</pre></body></html>")
    write_text(out / "report.html", page)
    return out / "report.html"
