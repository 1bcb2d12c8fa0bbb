"""The HTML report of ``vhr meso evaluate`` (seed 4.7): the scores first, then what they mean
on the skin, the settings last.

:func:`write_report` writes ``report.html`` and its figures under ``img/`` (matplotlib):

1. the test table (every method, the best baselines chosen on validation marked), the
   validation table beside it, and the split;
2. the false depth on pigment over the whole test set (:func:`pigment_bias`: the mean signed
   error and the L1 on pigment-only texels, per method);
3. per shown test sample (:func:`shown_samples`: one per identity in turn, each at another
   expression), one figure: the displacement of the ground truth and of each
   method (one diverging colour bar), its absolute error on the scored texels (one colour
   bar, 0 to the 99th percentile of the zero map's error, i.e. of the true detail), and the
   displacement under raking light (:func:`raking`);
4. per shown sample, a close-up of the window with the most pigment spots (freckles, flat
   moles: small parts of the ground truth's pigment mask, outlined): texture, ground truth
   and the methods side by side, where a shading heuristic turns pigment into false depth;
   and a close-up of about 8 mm where the true high band (pores, fine creases) is strongest
   (:func:`pore_figure`), displacement and raking light;
5. the settings, fits and timings.

Raking light (:func:`raking`): a shaded relief of the displacement alone, not a render of the
face: Lambertian shading of its normal map (:func:`vhr.meso.emboss.normal_map`, true scale,
no exaggeration) under a distant light ``elevation_deg`` above the surface, normalised so
that flat skin is mid grey; at a low elevation slopes of a few hundredths show.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vhr.io.atomic import write_text
from vhr.io.plots import pyplot as _plt
from vhr.io.plots import save_figure
from vhr.meso.emboss import normal_map

SHOWN = ("full", "no_sr", "single", "dark_is_deep", "dark_is_deep_rms", "darker_is_deeper", "train_mean",
         "train_median")
PIGMENT_SHOWN = ("full", "dark_is_deep_rms", "dark_is_deep", "darker_is_deeper", "train_mean")
COLUMNS = ("l1_mm", "l1_pigment_mm", "l1_medium_mm", "l1_high_mm", "l1_wrinkle_mm", "l1_flat_mm", "angular_deg",
           "angular_pigment_deg")
RAKING_ELEVATION_DEG = 10.0
RAKING_AZIMUTH_DEG = 135.0


def raking(disp: np.ndarray, texel_mm: float, elevation_deg: float = RAKING_ELEVATION_DEG,
           azimuth_deg: float = RAKING_AZIMUTH_DEG) -> np.ndarray:
    """(H, W) shaded relief of an (H, W) displacement (mm) on texels of ``texel_mm``: ``n . l /
    sin(elevation)`` clipped to [0, 2] and halved (flat = 0.5), ``l`` a distant light
    ``elevation_deg`` above the surface from ``azimuth_deg`` (counter-clockwise from +u;
    135: the upper left of the map)."""
    n = normal_map(disp, texel_mm, encoded=False)
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    ldir = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    return (0.5 * np.clip((n @ ldir) / np.sin(e), 0.0, 2.0)).astype(np.float32)


def pigment_bias(preds: dict, test: dict) -> dict:
    """method -> ``{"bias_mm", "l1_mm"}``: the mean signed error (prediction - truth; negative:
    false depth) and the mean absolute error over every pigment-only test texel."""
    out = {}
    for m, ps in preds.items():
        d = np.concatenate([p[g] - t[g] for p, t, g in zip(ps, test["total"], test["pigment"])]).astype(np.float64)
        out[m] = {"bias_mm": float(d.mean()) if d.size else float("nan"),
                  "l1_mm": float(np.abs(d).mean()) if d.size else float("nan")}
    return out


def _tex_rgb(tex: np.ndarray) -> np.ndarray:
    """Linear texture -> displayable sRGB-ish [0, 1] (normalised to its 99th percentile)."""
    x = np.clip(tex / max(float(np.percentile(tex, 99)), 1e-6), 0, 1)
    return x ** (1 / 2.2)


def sample_figure(path: Path, i: int, test: dict, preds: dict, per: dict, methods) -> dict:
    """One test sample: rows displacement / |error| / raking light, columns the ground truth and
    ``methods``; returns the colour scales used (mm)."""
    plt = _plt()
    gt, ev, tm = test["total"][i], test["eval"][i], test["mm_per_texel"]
    dlim = float(np.percentile(np.abs(gt[ev]), 99)) if ev.any() else 0.1
    elim = dlim                                        # the zero map's error is |gt|
    cols = ["ground truth"] + list(methods)
    fig, ax = plt.subplots(3, len(cols), figsize=(2.0 * len(cols) + 1.2, 6.6), dpi=80, squeeze=False)
    cm_err = plt.get_cmap("inferno").with_extremes(bad="0.75")
    ims = [None, None, None]
    for j, c in enumerate(cols):
        d = gt if j == 0 else preds[c][i]
        ims[0] = ax[0, j].imshow(d, cmap="RdBu_r", vmin=-dlim, vmax=dlim)
        if j == 0:
            ax[1, j].imshow(_tex_rgb(test["tex"][i]))
            ax[1, j].set_title("input texture (window)", fontsize=8)
        else:
            e = np.where(ev, per[c][i]["err"], np.nan)
            ims[1] = ax[1, j].imshow(e, cmap=cm_err, vmin=0, vmax=elim)
            ax[1, j].set_title(f"|error| L1 {per[c][i]['l1'] / max(per[c][i]['n'], 1):.4f}", fontsize=8)
        ims[2] = ax[2, j].imshow(raking(d, tm), cmap="gray", vmin=0, vmax=1)
        ax[0, j].set_title(c, fontsize=9)
        for r in range(3):
            ax[r, j].set_xticks([])
            ax[r, j].set_yticks([])
    fig.colorbar(ims[0], ax=list(ax[0]), fraction=0.02, pad=0.01, label="displacement mm")
    if ims[1] is not None:
        fig.colorbar(ims[1], ax=list(ax[1]), fraction=0.02, pad=0.01, label="|error| mm")
    fig.colorbar(ims[2], ax=list(ax[2]), fraction=0.02, pad=0.01, label="raking light")
    fig.suptitle(f"{test['name'][i]}: displacement, |error| on the scored texels (grey: not scored), "
                 f"raking light {RAKING_ELEVATION_DEG:.0f} deg", fontsize=10)
    save_figure(fig, path)
    return {"displacement_mm": dlim, "error_mm": elim}


def _energy_window(weight: np.ndarray, size: int) -> tuple[int, int]:
    """(row0, col0) of the ``size`` window with the largest sum of ``weight``."""
    c = np.pad(np.cumsum(np.cumsum(weight.astype(np.float64), 0), 1), ((1, 0), (1, 0)))
    s = c[size:, size:] - c[:-size, size:] - c[size:, :-size] + c[:-size, :-size]
    r, q = np.unravel_index(int(np.argmax(s)), s.shape)
    return int(r), int(q)


def _spots(pig: np.ndarray, size: int) -> np.ndarray:
    """The pigment-only texels in spots (freckles, moles: connected parts of at most
    ``(size // 6)^2`` texels, brows and stubble patches left out); all of them if none is."""
    import cv2  # lazy, as everywhere in vhr.meso: keeps the package import light

    n, lab, stats, _ = cv2.connectedComponentsWithStats(pig.astype(np.uint8), connectivity=8)
    small = np.zeros(n, bool)
    small[1:] = stats[1:, cv2.CC_STAT_AREA] <= max(4, (size // 6) ** 2)
    m = small[lab]
    return m if m.any() else pig




def _closeup(tex: np.ndarray, methods, interpolation: str = "antialiased"):
    """(fig, ax, cols) of a two-row close-up: columns the texture (drawn top left), the ground
    truth and ``methods``."""
    cols = ["texture", "ground truth"] + list(methods)
    fig, ax = _plt().subplots(2, len(cols), figsize=(2.0 * len(cols) + 1.2, 4.6), dpi=80, squeeze=False)
    ax[0, 0].imshow(_tex_rgb(tex), interpolation=interpolation)
    ax[0, 0].set_title("texture", fontsize=9)
    return fig, ax, cols


def _finish_closeup(path: Path, fig, ax, im, label: str, title: str) -> None:
    """No ticks, one colour bar over the first row, the title; saved to ``path``."""
    for a in ax.ravel():
        a.set_xticks([])
        a.set_yticks([])
    fig.colorbar(im, ax=list(ax[0]), fraction=0.02, pad=0.01, label=label)
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


def pigment_figure(path: Path, i: int, test: dict, preds: dict, methods) -> bool:
    """Close-up of the window of sample ``i`` with the most pigment spots (:func:`_spots`):
    texture, ground truth and ``methods``
    (displacement, pigment outlined; second row raking light). False if it has no pigment."""
    pig = test["pigment"][i]
    if not pig.any():
        return False
    side = pig.shape[0]
    size = max(16, side // 4)
    r0, c0 = _energy_window(_spots(pig, size), size)
    win = (slice(r0, r0 + size), slice(c0, c0 + size))
    gt, tm = test["total"][i][win], test["mm_per_texel"]
    dlim = max(float(np.percentile(np.abs(gt), 99)), 1e-3)
    fig, ax, cols = _closeup(test["tex"][i][win], methods)
    im = None
    for j, c in enumerate(cols):
        if c == "texture":
            ax[1, j].imshow(pig[win], cmap="gray", vmin=0, vmax=1)
            ax[1, j].set_title("pigment-only texels", fontsize=8)
        else:
            d = gt if c == "ground truth" else preds[c][i][win]
            im = ax[0, j].imshow(d, cmap="RdBu_r", vmin=-dlim, vmax=dlim)
            ax[0, j].contour(pig[win].astype(float), levels=[0.5], colors="k", linewidths=0.5)
            ax[1, j].imshow(raking(d, tm), cmap="gray", vmin=0, vmax=1)
            if c != "ground truth":
                g = pig[win]
                err = d[g] - gt[g]
                ax[1, j].set_title(f"pigment bias {err.mean():+.4f}\nL1 {np.abs(err).mean():.4f} mm", fontsize=7)
        ax[0, j].set_title(c, fontsize=9)
    _finish_closeup(path, fig, ax, im, "displacement mm",
                    f"{test['name'][i]}: pigment close-up (window rows {r0}-{r0 + size}, cols {c0}-{c0 + size}; "
                    "pigment outlined in black); second row raking light")
    return True


PORE_WINDOW_MM = 8.0


def pore_figure(path: Path, i: int, test: dict, preds: dict, methods, window_mm: float = PORE_WINDOW_MM) -> None:
    """Close-up of about ``window_mm`` of sample ``i`` where the true high band (pores, fine
    creases) is strongest on scored, pigment-free texels: texture, ground truth and ``methods``;
    first row the displacement minus its window mean (one colour bar), second row raking light
    (under the texture: the network's input, the texture at the input texel)."""
    side, tm = test["total"][i].shape[0], test["mm_per_texel"]
    size = int(np.clip(round(window_mm / max(tm, 1e-6)), 16, max(16, side // 4)))
    w = np.where(test["eval"][i] & ~test["pigment"][i], test["high"][i].astype(np.float64) ** 2, 0.0)
    r0, c0 = _energy_window(w, size)
    win = (slice(r0, r0 + size), slice(c0, c0 + size))
    gt = test["total"][i][win]
    gt = gt - gt.mean()
    dlim = max(float(np.percentile(np.abs(gt), 99)), 1e-3)
    fig, ax, cols = _closeup(test["tex"][i][win], methods, interpolation="nearest")
    im = None
    for j, c in enumerate(cols):
        if c == "texture":
            k = test["tex"][i].shape[0] // test["tex_in"][i].shape[0]      # the SR factor
            x_in = test["tex_in"][i][r0 // k:(r0 + size) // k, c0 // k:(c0 + size) // k]
            ax[1, j].imshow(_tex_rgb(x_in), interpolation="nearest")
            ax[1, j].set_title(f"network input (x{k} coarser)", fontsize=8)
        else:
            d = gt if c == "ground truth" else preds[c][i][win] - preds[c][i][win].mean()
            im = ax[0, j].imshow(d, cmap="RdBu_r", vmin=-dlim, vmax=dlim, interpolation="nearest")
            ax[1, j].imshow(raking(d, tm), cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        ax[0, j].set_title(c, fontsize=9)
    _finish_closeup(path, fig, ax, im, "displacement - window mean, mm",
                    f"{test['name'][i]}: pore close-up, {size * tm:.1f} mm ({size} texels of {tm:.3f} mm; rows "
                    f"{r0}-{r0 + size}, cols {c0}-{c0 + size}); second row raking light")


def shown_samples(seeds, n_show: int) -> list[int]:
    """Indices of up to ``n_show`` samples, taken in turn from each identity, the j-th identity
    starting at its j-th sample (so with one sample per expression the first figures show
    different expressions: wrinkles are in some only, the neutral face has none)."""
    by: dict = {}
    for i, s in enumerate(seeds):
        by.setdefault(s, []).append(i)
    lists = list(by.values())
    order = [lst[(r + j) % len(lst)] for r in range(max(map(len, lists), default=0))
             for j, lst in enumerate(lists) if r < len(lst)]
    return order[:n_show]


def _table(summary: dict, best: dict, cols=COLUMNS, spread: dict | None = None, seed_dependent=()) -> str:
    """HTML table of ``summary`` (method -> row); with ``spread`` (:func:`vhr.meso.evaluate.aggregate`)
    the methods in ``seed_dependent`` show ``mean ± std`` over the training seeds."""
    mark = {}
    for k, m in best.items():
        mark.setdefault(m, []).append(k)

    def cell(m, k):
        if spread is not None and m in seed_dependent and m in spread["std"]:
            return f"<td>{summary[m][k]:.4f} ± {spread['std'][m][k]:.4f}</td>"
        return f"<td>{summary[m][k]:.4f}</td>"

    head = "".join(f"<th>{k}</th>" for k in ("method",) + tuple(cols))
    body = "".join("<tr><td>%s%s</td>%s</tr>" % (
        m, f" <small>(best baseline: {', '.join(mark[m])})</small>" if m in mark else "",
        "".join(cell(m, k) for k in cols)) for m in summary)
    return f"<table border=1 cellpadding=3 style='border-collapse:collapse'><tr>{head}</tr>{body}</table>"


def _seed_table(per_seed: dict, methods, cols=("l1_mm", "l1_pigment_mm")) -> str:
    """HTML table: one row per training seed, the test ``cols`` of each of ``methods``."""
    head = "".join(f"<th>{m} {k}</th>" for m in methods for k in cols)
    body = "".join(f"<tr><td>{s}</td>" + "".join(f"<td>{v[m][k]:.4f}</td>" for m in methods for k in cols) + "</tr>"
                   for s, v in per_seed.items())
    return (f"<table border=1 cellpadding=3 style='border-collapse:collapse'><tr><th>seed</th>{head}</tr>"
            f"{body}</table>")


def write_report(out: Path, test: dict, preds: dict, per: dict, summary: dict, info: dict, n_show: int = 3,
                 spread: dict | None = None, per_seed: dict | None = None) -> Path:
    """``out/report.html`` with its figures under ``out/img`` (module docstring).

    test: the :func:`vhr.meso.dataset.load_split` dict scored; preds: method -> list of maps;
    per: method -> list of :func:`vhr.meso.metrics.metrics`; summary: method -> pooled test
    metrics (the mean over training seeds); info: the evaluation's info (``split``,
    ``best_baseline``, ``validation``, fits, settings, timings; shown last); spread: the
    :func:`vhr.meso.evaluate.aggregate` of the per-seed test summaries (the seed-dependent
    methods, ``info['seed_dependent']``, then show mean ± std); per_seed: seed -> test summary
    (a table of the seeds). ``preds`` and ``per`` (the figures) are one seed's
    (``info['figures_seed']``)."""
    out = Path(out)
    img = out / "img"
    img.mkdir(parents=True, exist_ok=True)
    for old in img.glob("*.png"):                      # figures of an earlier run in the same folder
        old.unlink()
    best = info.get("best_baseline", {})
    show = [m for m in SHOWN if m in preds]
    pshow = [m for m in PIGMENT_SHOWN if m in preds]
    bias = pigment_bias({m: preds[m] for m in preds if not m.startswith("oracle")}, test)
    parts = ["<h1>Mesoscopic detail (seed ch. 4): test identities</h1>",
             f"<p>Split: train identities {info.get('train_seeds')}, validation {info.get('val_seeds')} "
             f"(every fit and choice), test {info.get('test_seeds')} (scored once). Millimetres; L1 over the scored "
             "texels (skin, face region, seen with a best cosine of at least 0.5) and over the pigment-only ones; "
             "the baselines dark_is_deep* and darker_is_deeper add the networks' atlas prior.</p>",
             "<h2>Test scores</h2>"]
    dep = tuple(info.get("seed_dependent", ()))
    if spread is not None:
        seeds = info.get("training_seeds", [])
        parts.append(f"<p>{spread['seeds']} training seed(s) {seeds}: the networks ({', '.join(dep)}) show the mean "
                     "± the sample standard deviation (ddof 1) over the seeds; the baselines, references and oracles "
                     "do not depend on the training seed and are the same each seed. Figures below: seed "
                     f"{info.get('figures_seed')}.</p>")
    parts.append(_table(summary, best, spread=spread, seed_dependent=dep))
    if info.get("goals"):
        rows = "".join(f"<tr><td>{g['goal']}</td><td>{g['baseline']}</td><td>{g['method_hi']:.4f}</td>"
                       f"<td>{g['target']} x {g['baseline_lo']:.4f}</td><td>{g['ratio']:.3f}</td>"
                       f"<td>{'yes' if g['beats'] else 'no'}</td></tr>" for g in info["goals"])
        parts += ["<h3>Goals (full: mean + std; baseline: mean - std)</h3>",
                  "<table border=1 cellpadding=3 style='border-collapse:collapse'><tr><th>goal</th><th>baseline"
                  "</th><th>full mean+std</th><th>target x baseline mean-std</th><th>ratio of means</th>"
                  f"<th>beats</th></tr>{rows}</table>"]
    if per_seed and dep:
        parts += ["<h3>Per training seed (test)</h3>", _seed_table(per_seed, [m for m in dep if m in summary])]
    if info.get("validation"):
        parts += ["<h2>Validation scores (where the baselines were fitted and the best baseline chosen; networks: "
                  "mean over seeds)</h2>",
                  _table(info["validation"], best)]
    rows = "".join(f"<tr><td>{m}</td><td>{b['bias_mm']:+.4f}</td><td>{b['l1_mm']:.4f}</td></tr>" for m, b in bias.items())
    parts += ["<h2>False depth on pigment (all test samples)</h2>",
              "<p>Mean signed error (prediction - truth; negative: pigment made deeper than it is) and L1 on the "
              "pigment-only texels (freckles, flat moles, brows: no displacement of their own).</p>",
              "<table border=1 cellpadding=3 style='border-collapse:collapse'><tr><th>method</th><th>bias mm</th>"
              f"<th>L1 mm</th></tr>{rows}</table>"]
    for i in shown_samples(test["seed"], n_show):
        name = test["name"][i]
        sample_figure(img / f"{name}_maps.png", i, test, preds, per, show)
        parts += [f"<h2>{name}</h2>", f"<p><img src='img/{name}_maps.png'></p>"]
        if pigment_figure(img / f"{name}_pigment.png", i, test, preds, pshow):
            parts.append(f"<p><img src='img/{name}_pigment.png'></p>")
        pore_figure(img / f"{name}_pores.png", i, test, preds, show)
        parts.append(f"<p><img src='img/{name}_pores.png'></p>")
    parts += ["<p>Raking light: a shaded relief of each displacement map alone (Lambertian, true scale, light "
              f"{RAKING_ELEVATION_DEG:.0f} degrees above the surface from the upper left; flat skin mid grey), "
              "not a render of the face.</p>",
              "<h2>Settings, fits and timings</h2>", f"<pre>{json.dumps(info, indent=1, default=str)}</pre>"]
    html = ("<html><head><meta charset='utf-8'><title>vhr meso evaluate</title></head><body>"
            + "".join(parts) + "</body></html>")
    write_text(out / "report.html", html)
    return out / "report.html"


__all__ = ["COLUMNS", "pigment_bias", "raking", "write_report"]
