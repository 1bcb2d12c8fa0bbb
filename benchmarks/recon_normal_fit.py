"""Choose the normal fit's settings (:class:`vhr.recon.inverse.NormalFitConfig`) on the
development frames of ``vhr recon evaluate`` (seeds 8 smile and 9 jaw-open, the ``--fast``
rig: 6 views, 256 px), never on scored frames.

Makes the frames once in ``--work`` (``vhr.recon.evaluate.run`` with the gradient capture and
no baseline; its results section goes to a scratch file, not docs/results.md), then fits
every setting of the grid to each frame's warped mesh and prints, per setting, each frame's
face median / p90 (mm) and the mean median. The chosen setting has the lowest mean median
among those that lower both the median and the p90 of every frame; the last line is
``chosen=<setting> mean_median_mm=<x> warped_mean_median_mm=<y>``.

    python benchmarks/recon_normal_fit.py [--work /tmp/vhr-nf-dev]
"""

from __future__ import annotations

import argparse
import itertools
import os
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

FRAMES = ((8, "smile"), (9, "jaw-open"))
GRID = dict(cutoff_mm=(100.0, 150.0, 200.0), iterations=(8, 16), source=("specular", "diffuse"))


def make_frames(work: Path) -> None:
    """The development frames' captures, warped meshes and gradient captures in ``work``."""
    from vhr.recon.evaluate import run

    for s, e in FRAMES:
        if (work / f"seed{s}-{e}-256" / "recon.npz").is_file():
            continue
        old = os.environ.get("VHR_RESULTS_MD")
        os.environ["VHR_RESULTS_MD"] = str(Path(tempfile.mkdtemp()) / "results.md")
        try:
            run(work, fast=True, seeds=[s], expressions=[e], capture="gradients", baseline=False,
                show_progress=False, printer=lambda *_: None)
        finally:
            if old is None:
                os.environ.pop("VHR_RESULTS_MD", None)
            else:
                os.environ["VHR_RESULTS_MD"] = old


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", default=os.path.join(tempfile.gettempdir(), "vhr-nf-dev"),
                    help="folder of the development frames (made once, reused)")
    args = ap.parse_args()
    from vhr.recon.captures import read_captures
    from vhr.recon.evaluate import score
    from vhr.recon.inverse import NormalFitConfig, refine_normals
    from vhr.render.polarized import read_polarized_pairs
    from vhr.subject.template import load_template

    work = Path(args.work)
    make_frames(work)
    tmpl = load_template()
    still = tmpl.non_skin
    frames = []
    for s, e in FRAMES:
        d = work / f"seed{s}-{e}-256"
        with np.load(d / "recon.npz") as z:
            rec = {k: z[k] for k in ("ground_truth", "face_ids", "back_ids", "stage_warped")}
        frames.append((f"seed{s} {e}", read_captures(d), read_polarized_pairs(d / "polarized-ghosh2011"), rec))

    def errors(rec, v):
        sc = score(v, rec["ground_truth"], rec["face_ids"], rec["back_ids"])
        return sc.face_median, sc.face_p90

    warped = [errors(rec, rec["stage_warped"]) for *_, rec in frames]
    print("warped: " + "  ".join(f"{n} {m:.3f}/{p:.3f}" for (n, *_), (m, p) in zip(frames, warped)))
    best = None
    for values in itertools.product(*GRID.values()):
        g = dict(zip(GRID, values))
        cfg = replace(NormalFitConfig(), **g)
        errs = [errors(rec, refine_normals(rec["stage_warped"], tmpl.faces, cap.cameras, pairs, cfg, fixed=still,
                                           region=~still, progress=False).vertices)
                for _, cap, pairs, rec in frames]
        mean = float(np.mean([m for m, _ in errs]))
        ok = all(m < wm and p < wp for (m, p), (wm, wp) in zip(errs, warped))
        print(f"{g}: " + "  ".join(f"{m:.3f}/{p:.3f}" for m, p in errs) + f"  mean median {mean:.3f}"
              + ("" if ok else "  (not better on every frame)"), flush=True)
        if ok and (best is None or mean < best[1]):
            best = (g, mean)
    wmean = float(np.mean([m for m, _ in warped]))
    if best is None:
        print(f"chosen=none mean_median_mm=nan warped_mean_median_mm={wmean:.3f}")
    else:
        print("chosen=" + ",".join(f"{k}:{v}" for k, v in best[0].items())
              + f" mean_median_mm={best[1]:.3f} warped_mean_median_mm={wmean:.3f}")


if __name__ == "__main__":
    main()
