"""Benchmark: the per-frame cost of ``vhr.recon.pipeline.reconstruct`` (seed ch. 3, phases 1-2)
before and after the flow and Laplacian-solver speedups, on the same development frames in
the same run.

"Old" is the working tree with the flow modules and the eq 3.3 solver (``vhr/recon/{update,
correspond,warp,confidence,flow_pairs,laplacian}.py``) as they were at ``--baseline-rev``
(the commit before the speedups), run with that revision's defaults; "new" is the working
tree as it is, with ``PipelineConfig()`` (plus ``--new-config``). Each run is its own process
(the old one with a copy of the ``vhr`` package whose modules above are replaced, first on
``PYTHONPATH``), old and new alternating ``--reps`` times per frame; the time is
``reconstruct``'s own (imports and reading the captures excluded). Single-threaded flows
unless ``--flow-threads``; the machine's other work shares the cores, so only the ratio of
side-by-side runs means much.

Frames: development frames only (not the evaluation's, :mod:`vhr.recon.evaluate`), made
like the evaluation makes its captures when missing under ``--work``: the template (seed 0
neutral, its own views), the targets with uniform light, 64 spp and the noisy ground-truth
landmarks. Accuracy: :func:`vhr.recon.evaluate.score` of the final stage against the
capture's ground truth (visible face), pooled over the frames' vertices like the
evaluation's summary; whether old and new gave bitwise the same meshes.

The last line printed is exactly ``seconds_old=<a> seconds_new=<b> ratio=<b/a>
surface_median_old_mm=<x> surface_median_new_mm=<y>`` (seconds: median per frame, mean
over frames; goal: ratio <= 0.5 with the surface no worse).

Usage::

    python benchmarks/recon_frame.py                                  # seed 8 jaw-open, 512 px, 12 views
    python benchmarks/recon_frame.py --frames 8:jaw-open,9:smile --reps 2
    python benchmarks/recon_frame.py --new-config '{"update": {"dis_finest_scale": 1}}'
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BASELINE_REV = "fb6f5a6353f0e0302b01e8ba69e318461390af93"
BASELINE_MODULES = ("update", "correspond", "warp", "confidence", "flow_pairs", "laplacian")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default="8:jaw-open", help="development frames SEED:EXPRESSION, comma-separated")
    ap.add_argument("--width", type=int, default=512, help="image width (px)")
    ap.add_argument("--reps", type=int, default=1, help="old/new runs per frame (alternating)")
    ap.add_argument("--work", default=os.path.join(tempfile.gettempdir(), "vhr-recon-frame"),
                    help="folder of the captures (made when missing)")
    ap.add_argument("--baseline-rev", default=BASELINE_REV, help="git revision of the old flow and solver modules")
    ap.add_argument("--new-config", default="{}",
                    help='JSON overrides of PipelineConfig for the new run, "update" for UpdateConfig')
    ap.add_argument("--flow-threads", type=int, default=1, help="UpdateConfig.flow_threads of the new run")
    ap.add_argument("--worker", nargs=3, metavar=("CAPTURE", "CONFIG", "OUT"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.width < 64 or a.reps < 1 or a.flow_threads < 1:
        ap.error("need --width >= 64, --reps >= 1, --flow-threads >= 1")
    return a


def frames(spec: str) -> list[tuple[int, str]]:
    from vhr.recon.evaluate import FULL

    out = []
    for item in spec.split(","):
        s, _, e = item.strip().partition(":")
        if not s.isdigit() or not e:
            raise SystemExit(f"recon_frame.py: --frames wants SEED:EXPRESSION items, got {item!r}")
        if int(s) in FULL["seeds"] or int(s) == 0:
            raise SystemExit(f"recon_frame.py: seed {s} is the template or an evaluation frame; use development "
                             "frames (e.g. 8, 9)")
        out.append((int(s), e))
    return out


def make_captures(work: Path, width: int, todo: list[tuple[int, str]]) -> tuple[Path, list[Path]]:
    """The template and target folders, written as :func:`vhr.recon.evaluate.run` writes them."""
    import numpy as np

    import vhr.subject as S
    from vhr.recon.captures import write_captures
    from vhr.recon.evaluate import oracle_landmarks
    from vhr.stage.presets import load_rig

    tdir = work / f"template-{width}"
    if not (tdir / "template.npz").is_file():
        print(f"# rendering the template into {tdir}", flush=True)
        write_captures(tdir, S.make(0, "neutral", 1024), width=width, spp=64, template=True, seed=100,
                       light="uniform", show_progress=False)
    dirs = []
    for s, e in todo:
        cdir = work / f"seed{s}-{e}-{width}"
        if not (cdir / "ground_truth.npz").is_file():
            print(f"# rendering {cdir}", flush=True)
            subj = S.make(s, e, 1024)
            cams = list(load_rig("mvs-12", width=width))
            rng = np.random.default_rng([s, sum(map(ord, e)), width])
            write_captures(cdir, subj, width=width, spp=64, seed=1000 + s,
                           landmarks2d=oracle_landmarks(subj.vertices, cams, rng), light="uniform",
                           show_progress=False)
        dirs.append(cdir)
    return tdir, dirs


def baseline_package(rev: str, into: Path) -> Path:
    """A copy of the working tree's ``vhr`` package with :data:`BASELINE_MODULES` at ``rev``."""
    dst = into / "vhr"
    shutil.copytree(REPO / "vhr", dst, ignore=shutil.ignore_patterns("__pycache__"))
    for m in BASELINE_MODULES:
        rel = f"vhr/recon/{m}.py"
        r = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:{rel}"], capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"recon_frame.py: cannot read {rel} at --baseline-rev {rev}: {r.stderr.strip()}")
        (dst / "recon" / f"{m}.py").write_text(r.stdout)
    return into


def worker(capture: str, config: str, out: str) -> None:
    """Reconstruct one frame with the given config; write the stages and the time."""
    import time

    import numpy as np

    from vhr.recon.captures import read_captures, read_template
    from vhr.recon.pipeline import PipelineConfig, reconstruct
    from vhr.recon.update import UpdateConfig

    c = json.loads(config)
    tpl = read_template(c.pop("template"))
    upd = c.pop("update", {})
    cfg = PipelineConfig(**c, update=UpdateConfig(**upd))
    cap = read_captures(capture)
    t = time.perf_counter()
    res = reconstruct(cap, tpl, cfg, show_progress=False)
    secs = time.perf_counter() - t
    np.savez(out, seconds=secs, flows=res.timings.get("flows", np.nan),
             **{f"stage_{k}": v for k, v in res.stages.items()})


def run_one(capture: Path, template: Path, config: dict, out: Path, pythonpath: str | None) -> dict:
    import numpy as np

    env = dict(os.environ, VHR_NO_PROGRESS="1")
    if pythonpath:
        env["PYTHONPATH"] = pythonpath + os.pathsep + env.get("PYTHONPATH", "")
    cfg = json.dumps(dict(config, template=str(template)))
    r = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", str(capture), cfg, str(out)],
                       env=env, cwd=tempfile.gettempdir(), capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"recon_frame.py: the run on {capture} failed:\n{r.stderr[-3000:]}")
    z = np.load(out)
    return {k: z[k] for k in z.files}


def main(argv=None) -> None:
    a = parse_args(argv)
    if a.worker:
        worker(*a.worker)
        return
    import numpy as np

    from vhr.recon.captures import read_captures
    from vhr.recon.evaluate import regions, score

    todo = frames(a.frames)
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    tdir, cdirs = make_captures(work, a.width, todo)
    new_cfg = json.loads(a.new_config)
    new_cfg.setdefault("update", {})
    new_cfg["update"] = dict(new_cfg["update"], flow_threads=a.flow_threads)
    with tempfile.TemporaryDirectory() as tmp:
        base = str(baseline_package(a.baseline_rev, Path(tmp)))
        secs = {"old": [], "new": []}
        flows = {"old": [], "new": []}
        errs = {"old": [], "new": []}
        same_all = True
        for (s, e), cdir in zip(todo, cdirs):
            cap = read_captures(cdir)
            gt = cap.ground_truth
            face, back = regions(gt, cap.cameras)
            t = {"old": [], "new": []}
            fl = {"old": [], "new": []}
            final = {}
            for rep in range(a.reps):
                for which in ("old", "new"):
                    r = run_one(cdir, tdir, {} if which == "old" else new_cfg, Path(tmp) / f"{which}.npz",
                                base if which == "old" else None)
                    t[which].append(float(r["seconds"]))
                    fl[which].append(float(r["flows"]))
                    stages = [k for k in r if k.startswith("stage_")]
                    final[which] = r[stages[-1]]
                    print(f"# seed {s} {e} rep {rep + 1} {which}: {t[which][-1]:.1f} s (flows {fl[which][-1]:.1f} s)",
                          flush=True)
            same = bool(np.array_equal(final["old"], final["new"]))
            same_all &= same
            row = []
            for which in ("old", "new"):
                sc = score(final[which], gt, face, back)
                errs[which].append(sc.face_err)
                secs[which].append(statistics.median(t[which]))
                flows[which].append(statistics.median(fl[which]))
                row.append(f"{which} {secs[which][-1]:.1f} s (flows {flows[which][-1]:.1f} s) "
                           f"surface {sc.face_median:.4f} mm corr {sc.face_corr:.4f} mm")
            print(f"# seed {s} {e}: " + " | ".join(row) + f" | identical meshes: {same}", flush=True)
    so, sn = float(np.mean(secs["old"])), float(np.mean(secs["new"]))
    mo = float(np.median(np.concatenate(errs["old"])))
    mn = float(np.median(np.concatenate(errs["new"])))
    print(f"# flows: old {np.mean(flows['old']):.1f} s, new {np.mean(flows['new']):.1f} s per frame; "
          f"new config {json.dumps(new_cfg)}; identical meshes on every frame: {same_all}")
    print(f"seconds_old={so:.2f} seconds_new={sn:.2f} ratio={sn / so:.3f} surface_median_old_mm={mo:.4f} "
          f"surface_median_new_mm={mn:.4f}")


if __name__ == "__main__":
    main()
