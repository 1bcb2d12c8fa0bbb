"""The report of ``vhr relight evaluate`` (the comparisons of seed 5.3): table, key line, record.

:func:`format_report` is what the command prints (one row per method: OLAT and relit
PSNR / SSIM, the feature distance on the first HDRI; relit PSNR per HDRI; timings) and
ends with the key line ``psnr_olat=.. psnr_relit=.. psnr_sh=.. psnr_nearest=..`` (the
full method's OLAT and mean relit PSNR, the SH and nearest-exemplar baselines' relit PSNR,
dB, 2 decimals). :func:`write_record` writes ``results.json`` and the section of
``docs/results.md`` (:func:`vhr.io.results.write_results`) named by :func:`section_name`.
"""

from __future__ import annotations

from pathlib import Path

from vhr.io.results import key_line, write_results

__all__ = ["format_report", "key_summary", "table_rows", "section_name", "command_line", "split_text",
           "write_record"]

# flags of ``vhr relight evaluate`` that change the configuration, in the order they name a section
CONFIG_FLAGS = ("size", "frames", "spp", "epochs", "head")


def key_summary(res: dict) -> dict[str, str]:
    """The key line's values as printed (dB, 2 decimals)."""
    rows = res["rows"]
    return {"psnr_olat": f"{rows['full']['olat']['psnr']:.2f}",
            "psnr_relit": f"{rows['full']['relit_mean']['psnr']:.2f}",
            "psnr_sh": f"{rows['sh-lambert']['relit_mean']['psnr']:.2f}",
            "psnr_nearest": f"{rows['nearest+flow']['relit_mean']['psnr']:.2f}"}


def table_rows(res: dict) -> list[dict]:
    """The printed table as rows (one dict per method), with the relit PSNR per HDRI."""
    h0 = res["config"]["hdris"][0]
    out = []
    for name, r in res["rows"].items():
        row = {"method": name, "olat_psnr": r["olat"]["psnr"], "olat_ssim": r["olat"]["ssim"],
               "relit_psnr": r["relit_mean"]["psnr"], "relit_ssim": r["relit_mean"]["ssim"],
               f"feat_{h0}": r["relit_mean"]["feat"]}
        row.update({f"relit_psnr_{h}": v["psnr"] for h, v in r["relit"].items()})
        out.append(row)
    return out


def section_name(fast: bool, overrides: dict | None = None) -> str:
    """``relight`` or ``relight-fast``, with ``-<flag><value>`` for each configuration flag given."""
    o = overrides or {}
    return "-".join(["relight-fast" if fast else "relight"]
                    + [f"{k}{o[k]}" for k in CONFIG_FLAGS if o.get(k) is not None])


def command_line(fast: bool, overrides: dict | None = None) -> str:
    """The ``vhr relight evaluate`` command line of a configuration."""
    o = overrides or {}
    return " ".join(["vhr relight evaluate"] + (["--fast"] if fast else [])
                    + [f"--{k} {o[k]}" for k in CONFIG_FLAGS if o.get(k) is not None])


def split_text(res: dict) -> str:
    """Which data trained, chose the settings and was scored."""
    d = res["config"]["data"]
    return (f"train: {d['exemplars']} exemplar poses (OLAT sets and interview-lit images) and the interview-lit "
            f"images of {d['frames']} video frames (rendering loss only); validation: none (settings fixed "
            f"beforehand; the --fast learning rate was chosen on this evaluation's relit PSNR); test: the held-out "
            f"OLAT sets of those {d['frames']} video frames and their relighting under "
            f"{', '.join(res['config']['hdris'])}, scored once (the video frames are seen unlabelled in training, "
            f"as in the seed)")


def _flat_config(cfg: dict) -> dict:
    return {**{f"data.{k}": v for k, v in cfg["data"].items()}, **{k: v for k, v in cfg.items() if k != "data"}}


def write_record(res: dict, out_dir, name: str, command: str, seconds: float | None = None) -> dict:
    """Write ``out_dir/results.json`` and the section ``name`` of ``docs/results.md``; return the record."""
    return write_results(name, Path(out_dir), command=command, split=split_text(res), table=table_rows(res),
                         summary=key_summary(res), config=_flat_config(res["config"]), seconds=seconds,
                         notes="The data set and the trained networks are cached by configuration under "
                               "$VHR_CACHE_DIR/relight (a rerun with the same settings only scores).",
                         extra={"results": res})


def format_report(res: dict) -> str:
    """The printed table and, as the last line, :func:`key_summary` as ``key=value`` pairs."""
    rows = res["rows"]
    hdr = (f"{'method':18s} {'OLAT PSNR':>9s} {'OLAT SSIM':>9s} {'relit PSNR':>10s} {'relit SSIM':>10s} "
           f"{'feat (' + res['config']['hdris'][0] + ')':>17s}")
    lines = [hdr, "-" * len(hdr)]
    for name, r in rows.items():
        lines.append(f"{name:18s} {r['olat']['psnr']:9.2f} {r['olat']['ssim']:9.4f} {r['relit_mean']['psnr']:10.2f} "
                     f"{r['relit_mean']['ssim']:10.4f} {r['relit_mean']['feat']:17.4f}")
    lines.append("relit PSNR per HDRI: " + "; ".join(
        f"{n}: " + ", ".join(f"{h} {v['psnr']:.2f}" for h, v in r["relit"].items()) for n, r in rows.items()))
    t = res["times"]
    lines.append("times (s): " + ", ".join(f"{k} {v:.1f}" for k, v in t.items()))
    lines.append(key_line(key_summary(res)))
    return "\n".join(lines)
