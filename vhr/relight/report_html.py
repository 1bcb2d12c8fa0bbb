"""The HTML page of ``vhr relight evaluate`` (seed 5.3): what a person looks at first.

``report.html`` beside ``results.json``: the table of the run (relit PSNR per scored split,
mean ± std over the training seeds) and its "beats" lines; relit frames side by side
(the first transductive and the first inductive scored frame under the first HDRI: the
interview-lit input, the ground truth, ``full`` and the two baselines, each with its
absolute error below it on one colour scale and its PSNR on the frame's foreground); the
relit PSNR of the choose frames against training epochs for every run (the curves the
checkpoints were chosen on, with the baselines on the same frames as lines); the settings
last. Figures are PNGs written atomically (:mod:`vhr.io.plots`).
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from vhr.io.atomic import write_text
from vhr.io.plots import pyplot, save_figure
from vhr.relight.metrics import psnr_images

__all__ = ["write_report_html", "relit_figure", "curves_figure"]


def _display(img: np.ndarray, scale: float) -> np.ndarray:
    """Linear (H, W, 3) -> display [0, 1] (``scale`` times, clipped, gamma 2.2)."""
    return np.clip(np.asarray(img, np.float64) * scale, 0, 1) ** (1 / 2.2)


def relit_figure(path: Path, ex: dict) -> Path:
    """Rows: each shown frame's images (input, ground truth, methods) and their |error| maps."""
    plt = pyplot()
    names = list(ex["images"])
    methods = [n for n in names if n != "ground truth"]
    nf = len(ex["frames"])
    cols = 1 + len(names)
    fig, axes = plt.subplots(2 * nf, cols, figsize=(2.1 * cols + 0.9, 4.3 * nf), dpi=90, squeeze=False)
    im = None
    for r in range(nf):
        gt = ex["images"]["ground truth"][r]
        a = np.asarray(ex["alpha"][r]) > 0.5
        scale = 0.8 / max(float(np.percentile(gt[a], 99.5)) if a.any() else float(gt.max()), 1e-12)
        emax = 0.25                                  # |error| shown in display units of the ground truth
        top, bot = axes[2 * r], axes[2 * r + 1]
        top[0].imshow(np.clip(ex["input"][r], 0, 1))
        top[0].set_title(f"frame {ex['frames'][r]} ({ex['splits'][r]})\ninput (interview light)", fontsize=8)
        bot[0].axis("off")
        for c, n in enumerate(names, start=1):
            img = ex["images"][n][r]
            top[c].imshow(_display(img * a[..., None], scale))
            ttl = n if n == "ground truth" else \
                f"{n}\n{float(psnr_images(np.clip(img, 0, 1)[None], np.clip(gt, 0, 1)[None], a[None])[0]):.2f} dB"
            top[c].set_title(ttl, fontsize=8)
            if n in methods:
                err = np.abs(np.asarray(img, np.float64) - gt).mean(-1) * scale * a
                im = bot[c].imshow(err, cmap="magma", vmin=0, vmax=emax)
                bot[c].set_title("|error|", fontsize=7)
            else:
                bot[c].axis("off")
        for ax in [*top, *bot]:
            ax.set_xticks([])
            ax.set_yticks([])
    if im is not None:
        fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.5, label="|error| (display scale of the ground truth)")
    fig.suptitle(f"relit under {ex['hdri']} (PSNR on the exact foreground, as scored)", fontsize=10)
    return save_figure(fig, path)


def curves_figure(path: Path, res: dict, baselines: dict | None = None) -> Path | None:
    """Relit PSNR of the choose frames at every checkpoint evaluation, one line per run;
    ``baselines``: {name: dB on the same frames} drawn as horizontal lines. None when the run
    chose nothing (no choose frames)."""
    runs = [(v, s, c) for v, ch in res.get("choice", {}).items() for s, c in ch.get("curves", {}).items()]
    if not runs:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 3.8), dpi=90)
    colours = {"full": "tab:blue", "supervised-only": "tab:orange", "no-dual-gamma": "tab:green"}
    seen = set()
    for v, _s, c in runs:
        ax.plot(c["epochs"], c["scores"], color=colours.get(v, "grey"), lw=1, alpha=0.8,
                label=None if v in seen else v)
        seen.add(v)
        best = int(np.argmax(c["scores"]))
        ax.plot(c["epochs"][best], c["scores"][best], "o", ms=3, color=colours.get(v, "grey"))
    for (n, db), style in zip((baselines or {}).items(), ("--", ":")):
        ax.axhline(db, color="black", ls=style, lw=1, label=f"{n} (same frames)")
    ax.set_xlabel("epoch")
    ax.set_ylabel("relit PSNR, choose frames (dB)")
    ax.set_title("checkpoint evaluations on the choose frames (dots: the checkpoint kept)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def _table_html(rows: list[dict]) -> str:
    if not rows:
        return ""
    cols = list(rows[0])
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(r.get(c, '')))}</td>" for c in cols) + "</tr>"
                   for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def write_report_html(out_dir, record: dict, res: dict, examples: dict | None,
                      beats: list[str], choose_baselines: dict | None = None) -> Path:
    """Write ``out_dir/report.html`` and its figures; return the page's path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    parts = [f"<h1>Relighting evaluation: {html.escape(record['name'])}</h1>",
             f"<p><code>{html.escape(record['command'])}</code> &middot; commit {html.escape(str(record['commit']))}"
             f" &middot; {html.escape(str(record['date']))} &middot; {html.escape(str(record['machine']))}</p>",
             f"<p><b>{html.escape(record['key_line'])}</b></p>", _table_html(record["table"]),
             "<ul>" + "".join(f"<li>{html.escape(b)}</li>" for b in beats) + "</ul>"]
    if examples is not None and len(examples.get("frames", ())):
        relit_figure(out / "relit.png", examples)
        parts.append('<h2>Relit frames</h2><img src="relit.png" alt="relit frames">')
    if curves_figure(out / "choose_curves.png", res, choose_baselines) is not None:
        parts.append('<h2>Training: the choose frames</h2><img src="choose_curves.png" alt="choose curves">')
    parts += [f"<h2>Protocol</h2><p>{html.escape(record['split'])}</p>", "<h2>Settings</h2>",
              "<table>" + "".join(f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(str(v))}</td></tr>"
                                  for k, v in record["config"].items()) + "</table>"]
    style = ("body{font-family:sans-serif;max-width:1200px;margin:1em auto}table{border-collapse:collapse;"
             "font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px}img{max-width:100%}")
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>vhr relight {html.escape(record['name'])}"
            f"</title><style>{style}</style></head><body>" + "\n".join(parts) + "</body></html>\n")
    write_text(out / "report.html", page)
    return out / "report.html"
