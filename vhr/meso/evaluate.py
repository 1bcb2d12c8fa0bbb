"""``vhr meso evaluate``: every method trained on the training identities and scored once on
the held-out ones (seed 4.7).

The protocol (choices the seed leaves open are stated here):

* **Data**: :func:`vhr.meso.dataset.load_split` crops every map to the face window; the
  network input is the window's texture box-downsampled by the SR factor ``scale`` (4 in the
  seed: 1K -> 4K); every method outputs the displacement at the window's full resolution,
  compared with the subject's exact ground truth (mm).
* **Methods** (:data:`METHODS`): ``full`` (:meth:`vhr.meso.model.Model.predict`: Texture2Disp's
  two branches at the input size, D_L bicubic, D_H by the patch SR network with quilting);
  ablations ``no_sr`` (D_H bicubic instead of the SR network) and ``single`` (one pix2pix
  branch trained on the unseparated displacement, bicubic up); baselines ``dark_is_deep``
  and ``darker_is_deeper`` (:mod:`vhr.meso.darkdeep`, fitted on the training set, from the
  same input texture, upsampled bicubically); references ``zero`` (no detail) and
  ``train_mean`` (the per-texel mean training displacement: the atlas is shared, so it knows
  where folds usually are); the ground-truth oracles of :func:`vhr.meso.ceiling.oracle_predictions`.
* **Split**: the dataset's held-out identities are the test set, scored once; there is no
  validation split: the settings (:class:`vhr.meso.settings.Settings`) are fixed in advance
  and the baselines' parameters are fitted on the training samples.
* **Metrics**: :mod:`vhr.meso.metrics` (L1 overall, on pigment-only texels and per band;
  normal-map angular error), pooled over the test texels.

:func:`evaluate` writes ``report.html`` (:mod:`vhr.meso.report`) and ``results.json`` with
the section of ``docs/results.md`` (:func:`vhr.io.results.write_results`); its key line is
:func:`final_line`.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from vhr.errors import check
from vhr.io.results import key_line, write_results
from vhr.meso import darkdeep
from vhr.meso.ceiling import ORACLES, oracle_predictions
from vhr.meso.dataset import Dataset, load_split
from vhr.meso.metrics import metrics, pool
from vhr.meso.model import load_model
from vhr.meso.report import COLUMNS, write_report
from vhr.meso.resample import resize
from vhr.meso.settings import Settings
from vhr.meso.train import train_model

METHODS = ("full", "no_sr", "single", "dark_is_deep", "darker_is_deeper", "zero", "train_mean")


def _neutral_lookup(split_d: dict) -> dict:
    """seed -> that identity's neutral input texture, for the identities of a split that have one."""
    tex = {}
    for s_, e_, x_ in zip(split_d["seed"], split_d["expression"], split_d["tex_in"]):
        if e_ == "neutral":
            tex[s_] = x_
    return tex


def table_rows(summary: dict) -> list[dict]:
    """The printed table: one row per method and oracle present in ``summary``."""
    return [{"method": m, **{k: summary[m][k] for k in COLUMNS}} for m in METHODS + ORACLES if m in summary]


def key_summary(summary: dict) -> dict[str, str]:
    """The key line's values (4 decimals, as printed): the full method's L1 and dark-is-deep's,
    overall and on pigment-only texels."""
    f, d = summary["full"], summary["dark_is_deep"]
    return {"l1_mm": f"{f['l1_mm']:.4f}", "l1_darkdeep_mm": f"{d['l1_mm']:.4f}",
            "l1_pigment_mm": f"{f['l1_pigment_mm']:.4f}", "l1_pigment_darkdeep_mm": f"{d['l1_pigment_mm']:.4f}"}


def final_line(summary: dict) -> str:
    """The CLI's last line: ``l1_mm=.. l1_darkdeep_mm=.. l1_pigment_mm=.. l1_pigment_darkdeep_mm=..``."""
    return key_line(key_summary(summary))


def _split_text(info: dict) -> str:
    return (f"train: identities {info['train_seeds']} ({info['train_samples']} samples: networks, atlas prior, "
            f"baseline fits); validation: none (settings fixed in advance); test: held-out identities "
            f"{info['test_seeds']} ({info['test_samples']} samples), scored once")


def evaluate(ds: Dataset, out, st: Settings, show_progress: bool = True, *, name: str = "meso",
             command: str = "vhr meso evaluate") -> dict:
    """Train everything on the training identities, evaluate on the held-out ones; writes
    ``out/report.html`` and ``out/results.json`` with the section ``name`` of
    ``docs/results.md`` (``command``: the command line that reproduces it).

    Returns ``summary`` (method -> pooled metrics), ``info`` (data, split, fits, timings) and
    ``record`` (what :func:`vhr.io.results.write_results` wrote)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    train_d = load_split(ds, "train", st.scale)
    test_d = load_split(ds, "test", st.scale, window=train_d["window"])
    side = train_d["total"].shape[1]
    check(side % st.scale == 0 and (side // st.scale) % 16 == 0, "evaluate()", "res",
          f"a resolution whose face window / scale is a multiple of 16 (window {side}, scale {st.scale})", ds.res)
    tm = train_d["mm_per_texel"]
    ares = ds.res
    timing = {}
    t = time.perf_counter()
    train_model(train_d, out / "model.pt", st)
    timing["train_full_s"] = time.perf_counter() - t
    t = time.perf_counter()
    train_model(train_d, out / "model_single.pt", st, single=True)
    timing["train_single_s"] = time.perf_counter() - t
    full = load_model(out / "model.pt")
    single = load_model(out / "model_single.pt")
    dd = darkdeep.fit_dark_is_deep(train_d)
    neutral_train, neutral_test = _neutral_lookup(train_d), _neutral_lookup(test_d)
    has_dd2 = bool(neutral_train) and bool(neutral_test)
    dd2 = darkdeep.fit_darker_is_deeper(train_d, neutral_train.__getitem__, dd.size) if has_dd2 else None
    mean_map = train_d["total"].mean(0)
    preds = {m: [] for m in METHODS if m != "darker_is_deeper" or has_dd2}
    t = time.perf_counter()
    for i, x in enumerate(test_d["tex_in"]):
        preds["full"].append(full.predict(x))
        preds["no_sr"].append(full.predict(x, use_sr=False))
        preds["single"].append(single.predict(x))
        preds["dark_is_deep"].append(resize(darkdeep.dark_is_deep(x, dd.scale, dd.size), side))
        if has_dd2:
            seed = test_d["seed"][i]
            r = darkdeep.darker_is_deeper(x, neutral_test.get(seed, x), dd2)
            preds["darker_is_deeper"].append(resize(r["total"], side))
        preds["zero"].append(np.zeros((side, side), np.float32))
        preds["train_mean"].append(mean_map.astype(np.float32))
    timing["predict_s"] = time.perf_counter() - t
    oracles = oracle_predictions(test_d, st.scale)
    if oracles is not None:
        preds.update(oracles)
    per = {m: [metrics(p, test_d, i, ares, tm) for i, p in enumerate(ps)] for m, ps in preds.items()}
    summary = {m: pool(rows) for m, rows in per.items()}
    info = {"dataset": str(ds.root), "atlas_res": ares, "window": list(train_d["window"]), "input_size":
            full.input_size, "output_size": full.output_size, "scale": st.scale, "mm_per_texel": tm,
            "train_samples": len(train_d["name"]), "test_samples": len(test_d["name"]),
            "train_seeds": sorted(set(train_d["seed"])), "test_seeds": sorted(set(test_d["seed"])),
            "dark_is_deep": {"scale": dd.scale, "size": dd.size, "train_rms_mm": dd.rms_mm},
            "darker_is_deeper": asdict(dd2) if dd2 is not None else None, "settings": asdict(st),
            "timing_s": {**timing, "total_s": time.perf_counter() - t0}}
    write_report(out, test_d, preds, per, summary, info)
    config = {"atlas_res": ares, "window": list(train_d["window"]), "input_size": full.input_size,
              "output_size": full.output_size, **asdict(st)}
    record = write_results(name, out, command=command, split=_split_text(info), table=table_rows(summary),
                           summary=key_summary(summary), config=config, seconds=info["timing_s"]["total_s"],
                           notes="Report with error maps and renders: report.html beside results.json.",
                           extra={"info": info, "methods": summary})
    return {"summary": summary, "info": info, "record": record}


__all__ = ["METHODS", "evaluate", "final_line", "key_summary", "table_rows"]
