"""The HTML page of a reconstructed performance (``vhr recon sequence``, ``evaluate-sequence``).

* per-frame series over time (matplotlib): correspondence and surface error on the visible
  face, the temporal jitter (the second difference of the vertex positions, per frame)
  and the rigid pose, one line per phase and baseline;
* a looping side-by-side (an animated GIF, Pillow): the ground truth (when there is one)
  and the estimate, each frame's mesh seen from the front in its head frame, flat-shaded,
  with the estimate coloured by its correspondence error (0-5 mm, yellow to red);
* the tables of the run.

Everything is drawn from arrays; nothing is read back from the page.
"""

from __future__ import annotations

import functools
import html
from pathlib import Path

import numpy as np

from vhr.io.plots import pyplot as _plt

VMAX_MM = 5.0




LOG_SPREAD = 10.0   #: series whose medians differ by more than this factor get a log axis


def wants_log_axis(series: dict) -> bool:
    """True when every value of {name: (T,) values} is positive (NaN aside) and the series'
    medians differ by more than :data:`LOG_SPREAD` times."""
    vals = [np.asarray(v, np.float64) for v in series.values()]
    vals = [v[np.isfinite(v)] for v in vals]
    if not vals or not all(len(v) and (v > 0).all() for v in vals):
        return False
    meds = [float(np.median(v)) for v in vals]
    return max(meds) > LOG_SPREAD * min(meds)


def series_figure(path: Path, times: np.ndarray, series: dict, title: str, ylabel: str,
                  marks: np.ndarray | None = None) -> Path:
    """A line plot of {name: (T,) values} over ``times`` (s); ``marks``: (T,) bool frames
    drawn as dots (e.g. the frames settings were chosen on). Positive series whose medians
    differ by more than :data:`LOG_SPREAD` times (a drifting baseline beside millimetre
    errors) are drawn on a log axis, so the small ones stay readable."""
    from vhr.io.atomic import atomic_path

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.0, 3.0), dpi=90)
    for name, v in series.items():
        v = np.asarray(v, np.float64)
        ax.plot(times[:len(v)], v, label=name, lw=1.4)
        if marks is not None:
            m = np.asarray(marks, bool)[:len(v)]
            ax.plot(times[:len(v)][m], v[m], "o", ms=3, color=ax.lines[-1].get_color())
    if wants_log_axis(series):
        ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return path


def _shade(ax, V: np.ndarray, F: np.ndarray, values: np.ndarray | None, lim) -> None:
    """Flat-shaded front view (x, y) of the triangles facing +z, far ones first."""
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    front = n[:, 2] > 0.05
    order = np.flatnonzero(front)[np.argsort(tri[front, :, 2].mean(1))]
    light = np.clip(n[order] @ np.array([0.3, 0.4, 0.87]), 0.0, 1.0)
    if values is None:
        col = np.repeat((0.15 + 0.8 * light)[:, None], 3, 1)
    else:
        import matplotlib

        cm = matplotlib.colormaps["YlOrRd"]
        col = cm(Normalize(0.0, VMAX_MM)(values[F[order]].mean(1)))[:, :3] * (0.35 + 0.65 * light)[:, None]
    ax.add_collection(PolyCollection(tri[order, :, :2], facecolors=col, edgecolors=col, linewidths=0.3,
                                     antialiaseds=False))
    ax.set_xlim(*lim[0])
    ax.set_ylim(*lim[1])
    ax.set_aspect("equal")
    ax.axis("off")


def side_by_side_gif(path: Path, estimate: np.ndarray, faces: np.ndarray, rotations: np.ndarray,
                     translations: np.ndarray, ground_truth: np.ndarray | None = None,
                     corr_mm: np.ndarray | None = None, fps: float = 6.0, every: int = 1) -> Path:
    """An animated GIF: per frame the ground truth (if given) and the estimate, both in the
    estimate's head frame (``x_head = R^T (x - t)``), front view; ``corr_mm`` (T, V) colours
    the estimate (0-5 mm, yellow to red)."""
    import io

    from PIL import Image

    from vhr.io.atomic import atomic_path

    plt = _plt()
    T = len(estimate)
    head = lambda X, i: (np.asarray(X, np.float64) - translations[i]) @ rotations[i]     # noqa: E731
    e0 = head(estimate[0], 0)
    c = e0.mean(0)
    r = 0.6 * float(np.ptp(e0[:, 1]))
    lim = ((c[0] - r, c[0] + r), (c[1] - r, c[1] + r))
    frames = []
    for i in range(0, T, max(1, int(every))):
        cols = 1 + (ground_truth is not None)
        fig, axes = plt.subplots(1, cols, figsize=(2.4 * cols, 2.6), dpi=80, squeeze=False)
        k = 0
        if ground_truth is not None:
            _shade(axes[0, 0], head(ground_truth[i], i), faces, None, lim)
            axes[0, 0].set_title("ground truth", fontsize=8)
            k = 1
        _shade(axes[0, k], head(estimate[i], i), faces, None if corr_mm is None else corr_mm[i], lim)
        axes[0, k].set_title("estimate" + ("" if corr_mm is None else " (corr. 0-5 mm)"), fontsize=8)
        fig.suptitle(f"frame {i}", fontsize=8)
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        plt.close(fig)
        buf.seek(0)
        frames.append(Image.open(buf).convert("P", palette=Image.Palette.ADAPTIVE))
    with atomic_path(path, suffix=".gif") as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], loop=0,
                       duration=int(1000 / max(fps, 0.1)))
    return path


def table_html(rows: list[dict]) -> str:
    if not rows:
        return ""
    cols = list(rows[0])
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(r.get(c)))}</td>" for c in cols) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


def write_page(out_dir, title: str, tables: dict, figures: list, notes: str = "") -> Path:
    """``<out>/report.html``: a heading, ``notes`` (plain text), the {caption: rows} tables
    and the figures (paths under ``out``)."""
    from vhr.io.atomic import write_text

    out = Path(out_dir)
    parts = [f"<h1>{html.escape(title)}</h1>"]
    if notes:
        parts.append(f"<p>{html.escape(notes)}</p>")
    for cap, rows in tables.items():
        parts.append(f"<h2>{html.escape(cap)}</h2>{table_html(rows)}")
    for f in figures:
        rel = Path(f).relative_to(out).as_posix()
        parts.append(f'<p><img src="{html.escape(rel)}" alt="{html.escape(Path(f).stem)}"></p>')
    style = ("body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse;font-size:13px}"
             "td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}img{max-width:100%}")
    page = f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>" \
           f"<style>{style}</style></head><body>{''.join(parts)}</body></html>\n"
    path = out / "report.html"
    write_text(path, page)
    return path


def performance_page(out_dir, perf, res) -> Path:
    """The page of ``vhr recon sequence``: per-frame errors of every phase and the loop
    against the ground truth when the performance has one (a simulated performance), else
    the loop of the estimate alone. ``res``: :class:`vhr.recon.sequence.SequenceResult`."""
    from vhr.recon.evaluate import regions, score
    from vhr.recon.sequence_metrics import jitter_mm
    from vhr.subject.template import load_template

    out = Path(out_dir)
    img = out / "img"
    img.mkdir(exist_ok=True)
    faces = load_template().faces
    T = len(res.vertices)
    t = perf.times if perf.times is not None else np.arange(T, dtype=np.float64)
    figs, rows, gt = [], [], None
    has_gt = all((Path(d) / "ground_truth.npz").is_file() for d in perf.frame_dirs)
    if has_gt:
        gt = perf.ground_truth_vertices()
        ids = [regions(gt[i], perf.cameras)[0] for i in range(T)]
        common = functools.reduce(np.intersect1d, ids)     # seen in every frame
        series_c, series_s = {}, {}
        for name, X in [*res.stages.items(), ("final", res.vertices)]:
            sc = [score(X[i], gt[i], ids[i], np.zeros(0, int)) for i in range(T)]
            series_c[name] = np.array([s.face_corr for s in sc])
            series_s[name] = np.array([s.face_median for s in sc])
            rows.append({"phase": name, "surface (mm)": float(np.median(series_s[name])),
                         "corr (mm)": float(np.median(series_c[name])),
                         "jitter (mm)": jitter_mm(X, gt, common) if T >= 3 else float("nan")})
        figs += [series_figure(img / "corr.png", t, series_c, "correspondence error, visible face (median)", "mm"),
                 series_figure(img / "surface.png", t, series_s, "surface error, visible face (median)", "mm")]
    corr = None if gt is None else np.linalg.norm(res.vertices - gt, axis=-1) * 1e3
    figs.append(side_by_side_gif(img / "loop.gif", res.vertices, faces, res.rotations, res.translations,
                                 ground_truth=gt, corr_mm=corr))
    timing = [{"phase": k, "seconds": float(v)} for k, v in res.timings.items()]
    return write_page(out, "vhr recon sequence", {"phases, all frames": rows, "timings (this run)": timing}, figs,
                      notes=f"{T} frames; personalized template: frame {res.template_index}.")
