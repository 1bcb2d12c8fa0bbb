"""Benchmark: phase 2 of a performance (every frame from the shared template) on one worker
and on Ray workers, side by side in one run.

A small performance is simulated once (``--frames`` frames, ``--width`` px, ``--views``),
then phase 2 (:class:`vhr.recon.sequence.FrameJob` through
:func:`vhr.recon.frames_parallel.map_frames`) runs twice into fresh folders: the plain loop
(``cluster="none"``: one process) and Ray on this machine with ``--workers`` processes
(``cluster="local"``; Ray's start-up is counted). The meshes of the two runs must agree.
The last line: ``seconds_1=<plain loop> seconds_n=<Ray> workers=<n> speedup=<seconds_1 /
seconds_n> frame_seconds=<mean per frame, plain loop>``.

    python benchmarks/sequence_workers.py [--frames 6] [--width 192] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--width", type=int, default=192)
    ap.add_argument("--views", default="1,2,3,4,8,9")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--work", default=None, help="folder for the performance (default: a temporary one)")
    a = ap.parse_args()

    from vhr.recon.frames_parallel import map_frames
    from vhr.recon.performance import write_performance
    from vhr.recon.pipeline import PipelineConfig
    from vhr.recon.sequence import FrameJob, read_frame_result

    work = a.work or tempfile.mkdtemp(prefix="vhr-bench-seq-")
    views = tuple(int(v) for v in a.views.split(","))
    perf = write_performance(os.path.join(work, "perf"), 3, "default", a.frames, width=a.width, views=views, spp=16,
                             cluster="none", show_progress=False)
    cfg = PipelineConfig()
    times, meshes = {}, {}
    for name, cluster in (("plain", "none"), ("ray", "local")):
        out = os.path.join(tempfile.mkdtemp(prefix=f"vhr-bench-{name}-"), "phase2")
        t = time.perf_counter()
        res = map_frames(FrameJob(str(perf.path), out, cfg), range(a.frames), out_dir=out, cluster=cluster,
                         workers=a.workers, show_progress=False)
        times[name] = time.perf_counter() - t
        meshes[name] = np.stack([read_frame_result(os.path.join(out, f"{i:04d}"))[0] for i in range(a.frames)])
        if name == "plain":
            per_frame = float(np.mean([r["seconds"] for r in res]))
        print(f"{name:6s} {times[name]:7.1f} s for {a.frames} frames")
    diff = float(np.abs(meshes["plain"] - meshes["ray"]).max())
    print(f"largest vertex difference between the runs: {diff * 1e3:.4f} mm")
    print(f"seconds_1={times['plain']:.1f} seconds_n={times['ray']:.1f} workers={a.workers} "
          f"speedup={times['plain'] / times['ray']:.2f} frame_seconds={per_frame:.1f}")


if __name__ == "__main__":
    main()
