"""``vhr demo``: the README's main job.

Renders the default subject's 41-condition OLAT set (``ndt-931``) for two cameras of the
``mvs-12`` rig at 256 px (a face reads), relights it with two HDRIs and the interview
lighting, runs the stage validation at a small size, and writes an HTML page (the OLAT
grids, the relit images next to Mitsuba's direct envmap renders, a plot of the validation
numbers, the ``vhr view`` command that relights the OLAT folder live) whose path it prints
last. The page is static: it shows the command; it cannot start the viewer's server.
"""

from __future__ import annotations

import html
import json
import shlex
import time
from pathlib import Path

import numpy as np

from vhr.commands.common import add_leaf, add_subject_flags, progress_enabled, subject_parts
from vhr.errors import check


def _plot_validation(v, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vhr.io.atomic import atomic_path

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4), dpi=100)
    ns = sorted(v.env_err)
    ax[0].plot(ns, [100 * v.env_err[n] for n in ns], "o-", label="far field (angular resolution)")
    if v.env_err_near:
        ax[0].plot(ns, [100 * v.env_err_near[n] for n in ns], "s--", label="8 m dome (near field)")
    ax[0].set_xscale("log")
    ax[0].set_xticks(ns, [str(n) for n in ns])
    ax[0].set_xlabel("lighting conditions")
    ax[0].set_ylabel("relative L1 error (%)")
    ax[0].set_title(f"OLAT relighting vs envmap render ({v.hdri})")
    ax[0].legend(fontsize=8)
    ax[0].grid(alpha=0.3)
    ax[1].bar(["linearity\n(rel. L1)", "linearity\n(total flux)"], [100 * v.linearity_rel_err, 100 * v.linearity_flux_err],
              color=["#4c72b0", "#55a868"])
    ax[1].axhline(1.0, color="r", lw=1, ls="--", label="1 % goal")
    ax[1].set_ylabel("%")
    ax[1].set_title("direct render vs sum of OLATs")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def run_demo(out: Path, res: int = 256, spp: int = 16, subject="default", hdris=("studio", "courtyard"),
             validate_res: int = 48, validate_spp: int = 32, show_progress: bool = True) -> Path:
    """Run the demo; return the path of its ``index.html``. ``subject``: a ``--subject``
    spec or the (parts, info) of :func:`vhr.render.subjects.resolve_subject`."""
    from vhr.io.atomic import write_text
    from vhr.io.images import write_png
    from vhr.render.envmap import env_weights, load_hdri
    from vhr.render.olat import render_envmap, render_olat_set, write_olat_grids
    from vhr.render.relighting import relight
    from vhr.render.subjects import resolve_subject
    from vhr.render.validate import validate_stage
    from vhr.stage.patterns import interview
    from vhr.stage.presets import load_rig, load_stage

    check(res >= 16, "vhr demo", "--res", ">= 16", res)
    check(spp >= 1, "vhr demo", "--spp", ">= 1", spp)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    times: dict[str, float] = {}
    dome = load_stage("ndt-931")
    rig = load_rig("mvs-12", width=res)
    cams = [rig[2], rig[4]]
    parts, info = subject if isinstance(subject, tuple) else resolve_subject(subject, None, texture_res=512)
    t = time.perf_counter()
    olat = render_olat_set(parts, dome, cams, spp=spp, subject=info, show_progress=show_progress)
    olat.save(out / "olat")
    grids = write_olat_grids(olat, out)
    times["olat"] = time.perf_counter() - t
    scale = None
    rows = []
    for name in hdris:
        img = load_hdri(name)
        w = env_weights(dome, img)
        for k, cam in enumerate(cams):
            relit = relight(olat.images[k], w, dome.condition_power)
            ref = render_envmap(parts, cam, img, spp=max(64, 4 * spp))
            if scale is None:
                scale = 0.8 / max(float(np.percentile(ref, 99.5)), 1e-12)
            a = write_png(out / f"relit_{name}_{cam.name}.png", relit, exposure=scale)
            b = write_png(out / f"direct_{name}_{cam.name}.png", ref, exposure=scale)
            err = float(np.abs(relit - ref).sum() / max(np.abs(ref).sum(), 1e-12))
            rows.append((f"{name} / {cam.name}", a.name, b.name, err))
    pat = interview(dome)
    for k, cam in enumerate(cams):
        relit = relight(olat.images[k], pat.condition_weights(dome) * dome.condition_power[:, None], dome.condition_power)
        write_png(out / f"relit_interview_{cam.name}.png", relit, exposure=scale or 1.0)
    times["relight"] = time.perf_counter() - t - times["olat"]
    t = time.perf_counter()
    v = validate_stage(parts, res=validate_res, spp=validate_spp, show_progress=show_progress)
    times["validate"] = time.perf_counter() - t
    _plot_validation(v, out / "validation.png")
    (out / "validation.txt").write_text(v.table() + "\n" + v.last_line() + "\n")
    times["total"] = time.perf_counter() - t0
    write_text(out / "summary.json", json.dumps({"times_s": times, "validation": v.last_line(),
                                                 "subject": info, "res": res, "spp": spp}, indent=1))
    e = html.escape
    cells = "\n".join(
        f"<tr><td>{e(lbl)}</td><td><img src='{a}'></td><td><img src='{b}'></td><td>{err:.2%}</td></tr>"
        for lbl, a, b, err in rows)
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>vhr demo</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}}
img{{image-rendering:pixelated;max-width:100%}} td{{padding:4px;vertical-align:middle}}
table{{border-collapse:collapse}} tr:nth-child(even){{background:#f4f4f4}} pre{{background:#f4f4f4;padding:1em}}</style>
</head><body>
<h1>vhr demo: a simulated light stage</h1>
<p>Subject: {e(json.dumps(info))}. Stage <b>{e(dome.name)}</b>: {dome.n_leds} LEDs on a {dome.diameter:g} m dome,
{dome.n_conditions} conditions of {dome.bank_sizes.min()}-{dome.bank_sizes.max()} LEDs (seed 5.2.1).
Cameras {', '.join(c.name for c in cams)} of rig mvs-12 at {res} px, {spp} spp. Total time {times['total']:.0f} s
(OLAT {times['olat']:.0f} s, relighting and reference renders {times['relight']:.0f} s, validation {times['validate']:.0f} s).</p>
<h2>OLAT reflectance fields (one image per condition)</h2>
{''.join(f"<p>{e(p.stem)}<br><img src='{p.name}' style='width:100%'></p>" for p in grids)}
<h2>Live relighting</h2>
<p>Relight this OLAT set interactively (any HDRI, rotation, exposure, solo or mute a condition) in
the WebGL2 viewer, served on 127.0.0.1 (docs/viewer.md):</p>
<pre>vhr view {e(shlex.quote(str((out / "olat").resolve())))}</pre>
<h2>Image-based relighting</h2>
<p>Left: the OLAT set relit with the HDRI's weights (the map integrated over each condition's region).
Right: Mitsuba's direct render under the same <code>envmap</code>. Last column: relative L1 difference
(Monte Carlo noise of both renders included).</p>
<table><tr><th>HDRI / camera</th><th>relit from OLATs</th><th>Mitsuba envmap render</th><th>rel. L1</th></tr>
{cells}</table>
<p>Interview lighting (seed 5.1): {''.join(f"<img src='relit_interview_{c.name}.png'> " for c in cams)}</p>
<h2>Validation</h2>
<img src="validation.png">
<pre>{e(v.table())}
{e(v.last_line())}</pre>
<p>Reproduce: <code>vhr validate stage --res {validate_res} --spp {validate_spp}</code>.</p>
</body></html>"""
    write_text(out / "index.html", page)
    return out / "index.html"


def cmd_demo(args) -> int:
    hdris = [h for h in args.hdri.split(",") if h]
    check(len(hdris) >= 1, "vhr demo", "--hdri", "one or more comma-separated HDRI names", args.hdri)
    page = run_demo(Path(args.out), res=args.res, spp=args.spp, subject=subject_parts(args, texture_res=512),
                    hdris=hdris,
                    validate_res=args.validate_res, validate_spp=args.validate_spp,
                    show_progress=progress_enabled(args))
    print(f"relight it live: vhr view {shlex.quote(str((Path(args.out) / 'olat').resolve()))}")
    print(page.resolve())
    return 0


def register(sub, groups: dict) -> None:
    p = add_leaf(sub, "demo", "the main job: OLATs of the default subject, relit, validated, as an HTML page", cmd_demo,
             "Render the default digital human's 41-condition OLAT set for two cameras, relight it with two HDRIs "
             "and the interview lighting, validate the stage, and write an HTML page (its path is printed last).")
    p.add_argument("--out", default="vhr-demo", help="output directory")
    p.add_argument("--res", type=int, default=256, help="image width of the OLAT renders (256: a face reads)")
    p.add_argument("--spp", type=int, default=16, help="samples per pixel")
    add_subject_flags(p, albedo=True)
    p.add_argument("--hdri", default="studio,courtyard", help="comma-separated HDRIs")
    p.add_argument("--validate-res", type=int, default=48, help="image size of the validation renders")
    p.add_argument("--validate-spp", type=int, default=32, help="samples per pixel of the validation")
