"""The report of ``vhr relight evaluate`` (the comparisons of seed 5.3): table, key line, record.

:func:`format_report` is what the command prints (one row per method: relit PSNR on the
transductive, inductive and pooled scored frames, OLAT PSNR, relit SSIM and the feature
distance, each mean ± std over the training seeds; relit PSNR per HDRI; the settings
chosen on the choose frames; whether the full method beats each baseline by mean minus
std; timings) and ends with the key line ``psnr_olat=.. psnr_relit=.. psnr_sh=..
psnr_nearest=..`` (the full method's OLAT and mean relit PSNR, the SH and
nearest-exemplar baselines' relit PSNR: means over the seeds on the pooled scored
frames, dB, 2 decimals). :func:`write_record` writes ``results.json`` and the section of
``docs/results.md`` (:func:`vhr.io.results.write_results`) named by :func:`section_name`.
"""

from __future__ import annotations

from pathlib import Path

from vhr.io.results import key_line, write_results

__all__ = ["format_report", "key_summary", "table_rows", "beats_lines", "section_name", "command_line",
           "split_text", "write_record"]

# flags of ``vhr relight evaluate`` that change the configuration, in the order they name a section
CONFIG_FLAGS = ("size", "frames", "spp", "epochs", "depth", "output-stride", "head", "ema", "seeds")


SPLIT_LABEL = {"transductive": "trans", "inductive": "ind", "pooled": "pooled"}


def _pm(st: dict, digits: int = 2) -> str:
    return f"{st['mean']:.{digits}f} ± {st['std']:.{digits}f}"


def key_summary(res: dict) -> dict[str, str]:
    """The key line's values as printed (dB, 2 decimals): means over the seeds on the pooled
    scored frames (transductive and inductive)."""
    rows = res["rows"]
    sp = "pooled" if "pooled" in rows["full"] else next(iter(rows["full"]))
    return {"psnr_olat": f"{rows['full'][sp]['olat_psnr']['mean']:.2f}",
            "psnr_relit": f"{rows['full'][sp]['relit_psnr']['mean']:.2f}",
            "psnr_sh": f"{rows['sh-lambert'][sp]['relit_psnr']['mean']:.2f}",
            "psnr_nearest": f"{rows['nearest+flow'][sp]['relit_psnr']['mean']:.2f}"}


def table_rows(res: dict) -> list[dict]:
    """The table of docs/results.md (one dict per method): relit PSNR per scored split and
    pooled, OLAT PSNR, relit SSIM (pooled) and the feature distance (pooled), each
    "mean ± std" over the seeds, and the pooled relit PSNR per HDRI (means)."""
    out = []
    for name, r in res["rows"].items():
        row = {"method": name, "seeds": len(r[next(iter(r))]["relit_psnr"]["values"])}
        for sp in r:
            row[f"relit_psnr_{SPLIT_LABEL[sp]}"] = _pm(r[sp]["relit_psnr"])
        sp = "pooled" if "pooled" in r else next(iter(r))
        row["olat_psnr"] = _pm(r[sp]["olat_psnr"])
        row["relit_ssim"] = _pm(r[sp]["relit_ssim"], 4)
        row["feat"] = _pm(r[sp]["feat"], 3)
        row.update({f"relit_psnr_{h}": round(v["mean"], 2) for h, v in r[sp]["relit_psnr_by_hdri"].items()})
        out.append(row)
    return out


def beats_lines(res: dict) -> list[str]:
    """One line per scored split: does the full method beat each baseline by mean minus std?"""
    out = []
    for sp, d in res["beats"].items():
        out.append(f"beats ({sp}, mean - std > baseline mean + std): " + "; ".join(
            f"{b}: {'yes' if v['beats'] else 'NO'} (margin {v['margin']:+.2f} dB, low {v['margin_low']:+.2f} dB)"
            for b, v in d.items()))
    return out


def section_name(fast: bool, overrides: dict | None = None) -> str:
    """``relight``, ``relight-fast`` or ``relight-<preset>`` (``overrides["preset"]``, e.g.
    ``relight-seed``), with ``-<flag><value>`` for each configuration flag given."""
    o = overrides or {}
    pre = o.get("preset")
    base = "relight-fast" if fast else (f"relight-{pre}" if pre and pre != "default" else "relight")
    return "-".join([base] + [f"{k}{o[k]}" for k in CONFIG_FLAGS if o.get(k) is not None])


def command_line(fast: bool, overrides: dict | None = None) -> str:
    """The ``vhr relight evaluate`` command line of a configuration."""
    o = overrides or {}
    pre = o.get("preset")
    return " ".join(["vhr relight evaluate"] + (["--fast"] if fast else [])
                    + ([f"--preset {pre}"] if pre and not fast else [])
                    + [f"--{k} {o[k]}" for k in CONFIG_FLAGS if o.get(k) is not None])


def _sh_text(res: dict) -> str:
    """``, and the SH baseline's form (...)`` when the choose frames chose it."""
    sh = res.get("sh_form") or {}
    if not sh.get("choose_scores"):
        return ""
    return (f", and the SH baseline's form ({sh['form']}; choose relit PSNR "
            + ", ".join(f"{k} {v:.2f}" for k, v in sh["choose_scores"].items()) + ")")


def split_text(res: dict) -> str:
    """Which data trained, chose the settings and was scored."""
    d = res["config"]["data"]
    f = res["frames"]

    def span(v):
        return f"{len(v)} frame{'s' if len(v) > 1 else ''} ({v[0]}-{v[-1]})" if v else "none"
    lrs = ", ".join(f"{k} lr {v['lr']:g}" for k, v in res["choice"].items())
    return (f"train: {d['exemplars']} exemplar poses (OLAT sets and interview-lit images, labelled) and the "
            f"transductive video frames (interview-lit images only, rendering loss); choose: {span(f['choose'])} "
            f"of the video, never trained on, their held-out OLAT sets relit under "
            f"{', '.join(res['config']['hdris'])} choose each variant's Adam learning rate from "
            f"{res['config']['lrs'] or [res['config']['lr']]} (seed {res['seeds'][0]}; chosen: {lrs}) and every "
            f"run's checkpoint{_sh_text(res)}; scored once, after every choice: transductive {span(f['transductive'])} (seen "
            f"unlabelled in training, as in the seed) and inductive {span(f['inductive'])} (never seen; the end of "
            f"the video); the key line is the pooled scored frames (both sets, each frame alike); every value is "
            f"the mean ± sample std (ddof 1) over training seeds {res['seeds']} (baselines: no training seed, std 0); "
            f"'beats' = full mean - std > baseline mean + std; feat: EfficientNet-Lite0 blocks "
            f"{tuple(res.get('feature_layers', ()))}, which no loss uses")


def _flat_config(cfg: dict) -> dict:
    return {**{f"data.{k}": v for k, v in cfg["data"].items()}, **{k: v for k, v in cfg.items() if k != "data"}}


def write_record(res: dict, out_dir, name: str, command: str, seconds: float | None = None) -> dict:
    """Write ``out_dir/results.json`` and the section ``name`` of ``docs/results.md`` (with the
    "beats" lines in its notes); return the record."""
    cache = ("The data set and the trained networks are cached by configuration under $VHR_CACHE_DIR/relight (a "
             "rerun with the same settings only scores); 'took' is this invocation's time, 'reused' the cached "
             "work's, as each part timed itself when it was done.")
    return write_results(name, Path(out_dir), command=command, split=split_text(res), table=table_rows(res),
                         summary=key_summary(res), config=_flat_config(res["config"]), seconds=seconds,
                         notes="\n".join([f"- {ln}" for ln in beats_lines(res)]
                                         + ["", "Table cells: mean ± sample std (ddof 1) over the training seeds. "
                                            + cache]),
                         extra={"results": res}, reused=res.get("reused"))


def format_report(res: dict) -> str:
    """The printed table, the "beats" lines and, as the last line, :func:`key_summary` as
    ``key=value`` pairs."""
    rows = res["rows"]
    splits = list(rows["full"])
    n = len(res["seeds"])
    hdr = (f"{'method':16s} " + " ".join(f"{'relit PSNR ' + SPLIT_LABEL[sp]:>17s}" for sp in splits)
           + f" {'OLAT PSNR':>15s} {'relit SSIM':>17s} {'feat':>15s}")
    lines = [f"mean ± std over {n} training seed(s) {res['seeds']} (baselines: deterministic); "
             f"OLAT PSNR, SSIM, feat on the pooled scored frames; feat (lower is better) on "
             f"{res['config']['hdris'][0]}", hdr, "-" * len(hdr)]
    for name, r in rows.items():
        sp = "pooled" if "pooled" in r else splits[0]
        lines.append(f"{name:16s} " + " ".join(f"{_pm(r[s]['relit_psnr']):>17s}" for s in splits)
                     + f" {_pm(r[sp]['olat_psnr']):>15s} {_pm(r[sp]['relit_ssim'], 4):>17s} "
                       f"{_pm(r[sp]['feat'], 3):>15s}")
    lines.append("relit PSNR per HDRI (pooled, means): " + "; ".join(
        f"{nm}: " + ", ".join(f"{h} {v['mean']:.2f}" for h, v in r["pooled" if "pooled" in r else splits[0]]
                               ["relit_psnr_by_hdri"].items()) for nm, r in rows.items()))
    for v, c in res.get("choice", {}).items():
        sc = [f"lr {k}: {x:.2f}" for k, x in c["lr_scores"].items() if x is not None]
        if not sc:
            lines.append(f"{v}: lr {c['lr']:g}, last checkpoint (no choose frames: nothing chosen)")
            continue
        lines.append(f"chosen on the choose frames: {v}: lr {c['lr']:g} (choose relit PSNR " + ", ".join(sc)
                     + "); checkpoint epochs " + ", ".join(f"seed {k}: {e}" for k, e in c["epochs"].items()))
    sh = res.get("sh_form") or {}
    if sh.get("choose_scores"):
        lines.append(f"chosen on the choose frames: sh-lambert: form {sh['form']} (choose relit PSNR "
                     + ", ".join(f"{k}: {v:.2f}" for k, v in sh["choose_scores"].items()) + ")")
    lines += beats_lines(res)
    t = res["times"]
    lines.append("times (s): " + ", ".join(f"{k} {v:.1f}" for k, v in t.items()))
    lines.append(key_line(key_summary(res)))
    return "\n".join(lines)
