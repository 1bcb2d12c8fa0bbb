"""The reconstruction pipeline (vhr.recon.pipeline) on a tiny configuration.

Four views at 128 px of seed 5 smiling, reconstructed from a template of the same identity
in neutral (the seed's "another pose of the same subject" reference, whose texture matches)
with landmarks perturbed by seeded noise: the warping iterations must beat the
landmarks-only fit, and the stages, timings and outputs must be consistent.
"""

from __future__ import annotations

import numpy as np
import pytest

VIEWS = (2, 3, 8, 9)
WIDTH = 128


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    import vhr.subject as S
    from vhr.recon.captures import read_captures, read_template, write_captures
    from vhr.recon.evaluate import oracle_landmarks
    from vhr.stage.presets import load_rig

    d = tmp_path_factory.mktemp("recon")
    cams = [load_rig("mvs-12", width=WIDTH)[i] for i in VIEWS]
    tpl = S.make(5, "neutral", 512)
    write_captures(d / "template", tpl, width=WIDTH, views=VIEWS, spp=32, light="uniform", template=True,
                   show_progress=False)
    tgt = S.make(5, "smile", 512)
    lm = oracle_landmarks(tgt.vertices, cams, np.random.default_rng(1), noise_px_512=6.0)
    write_captures(d / "target", tgt, width=WIDTH, views=VIEWS, spp=32, light="uniform", seed=3,
                   landmarks2d=lm, show_progress=False)
    return d, read_captures(d / "target"), read_template(d / "template")


def test_pipeline_improves_over_landmarks(tiny):
    from vhr.recon.evaluate import regions, score
    from vhr.recon.pipeline import PipelineConfig, reconstruct

    _, cap, tpl = tiny
    res = reconstruct(cap, tpl, PipelineConfig(iterations=3, polish=2, landmarks="file"), show_progress=False)
    assert res.landmark_source == "file"
    assert list(res.stages) == ["registered", "landmarks", "warp-1", "warp-2", "warp-3", "polish-1", "polish-2"]
    # gamma 0 first (reference cues only), stereo only from the last warp iteration on
    assert res.cues[0][0] == 0 and res.cues[0][1] > 0
    assert all(c[1] == 0 and c[0] > 0 for c in res.cues[2:])
    assert res.vertices.shape == tpl.vertices.shape and np.isfinite(res.vertices).all()
    face, back = regions(cap.ground_truth, cap.cameras)
    lm = score(res.stages["landmarks"], cap.ground_truth, face, back)
    fin = score(res.vertices, cap.ground_truth, face, back)
    assert fin.face_corr < lm.face_corr
    assert fin.face_median < lm.face_median
    assert all(c[2] > 100 for c in res.cues)       # confident vertices every iteration
    assert res.seconds > 0 and set(res.timings) >= {"landmarks", "flows", "update", "regularize"}


def test_polish_recomputes_flows_without_the_template(tiny, monkeypatch):
    """Each polish iteration recomputes the flows (stereo only); the seed's schedule keeps
    its two computations (start, after iteration 2)."""
    import vhr.recon.pipeline as PL

    _, cap, tpl = tiny
    calls = []
    real = PL.compute_flows

    def spy(*a, **k):
        calls.append(k.get("reference", True))
        return real(*a, **k)

    monkeypatch.setattr(PL, "compute_flows", spy)
    PL.reconstruct(cap, tpl, PL.PipelineConfig(iterations=3, polish=2, landmarks="file"), show_progress=False)
    assert calls == [True, False, False, False]
    with pytest.raises(Exception, match="polish"):
        PL.PipelineConfig(polish=-1)


def test_dense_mesh_in_the_loop(tiny):
    """``dense_grid`` (3.4.3): the dense update runs in every iteration and the result still
    beats the landmark fit."""
    from vhr.recon.evaluate import regions, score
    from vhr.recon.pipeline import PipelineConfig, reconstruct

    _, cap, tpl = tiny
    res = reconstruct(cap, tpl, PipelineConfig(iterations=3, polish=1, dense_grid=64, landmarks="file"),
                      show_progress=False)
    assert res.timings["dense"] > 0 and np.isfinite(res.vertices).all()
    face, back = regions(cap.ground_truth, cap.cameras)
    assert score(res.vertices, cap.ground_truth, face, back).face_median < \
        score(res.stages["landmarks"], cap.ground_truth, face, back).face_median
    with pytest.raises(Exception, match="dense_grid"):
        PipelineConfig(dense_grid=8)


def test_write_result_and_cli(tiny, tmp_path):
    from vhr.cli import main

    d, _, _ = tiny
    out = tmp_path / "out"
    rc = main(["recon", "frame", "--captures", str(d / "target"), "--template", str(d / "template"),
               "--out", str(out), "--iterations", "1", "--landmarks", "file", "-q"])
    assert rc == 0
    assert (out / "mesh.obj").is_file() and (out / "report.json").is_file()
    with np.load(out / "result.npz") as z:
        assert z["vertices"].shape[1] == 3 and "stage_landmarks" in z


def test_landmarks_file_missing_is_input_error(tiny, tmp_path):
    import shutil

    from vhr.errors import InputError
    from vhr.recon.captures import read_captures
    from vhr.recon.pipeline import PipelineConfig, reconstruct

    d, _, tpl = tiny
    c2 = tmp_path / "nolm"
    shutil.copytree(d / "target", c2)
    (c2 / "landmarks.json").unlink()
    with pytest.raises(InputError, match="landmarks"):
        reconstruct(read_captures(c2), tpl, PipelineConfig(iterations=0, landmarks="file"), show_progress=False)


@pytest.mark.slow
def test_evaluate_fast_last_line(tmp_path):
    """``vhr recon evaluate --fast`` end to end (minutes): the last line's format and sanity."""
    import re

    from vhr.recon.evaluate import run

    lines = []
    res = run(tmp_path, fast=True, show_progress=False, printer=lines.append)
    m = re.fullmatch(r"median_err_mm=([\d.]+) p90_err_mm=([\d.]+) corr_err_mm=([\d.]+) "
                     r"landmark_only_mm=([\d.]+) seconds=([\d.]+)", lines[-1])
    assert m, lines[-1]
    s = res["summary"]
    assert s["p90_err_mm"] >= s["median_err_mm"] > 0 and s["seconds"] > 0
    frame = res["frames"][0]["scores"]
    assert frame["warped"]["face_median"] < frame["landmarks"]["face_median"]


def test_write_stages_round_trip(tmp_path):
    """recon evaluate keeps every stage's mesh and per-vertex errors (recon.npz)."""
    from vhr.recon.evaluate import score, write_stages
    from vhr.subject.template import load_template

    tpl = load_template()
    rng = np.random.default_rng(0)
    gt = tpl.vertices.astype(np.float64)
    face = np.flatnonzero(tpl.vertex_part == 0)[:200]
    back = np.flatnonzero(tpl.vertex_part == 0)[200:260]
    stages = {"landmarks": gt + rng.normal(0, 1e-3, gt.shape), "warped": gt + rng.normal(0, 5e-4, gt.shape)}
    sc = {k: score(v, gt, face, back) for k, v in stages.items()}
    write_stages(tmp_path / "recon.npz", stages, gt, face, back, sc)
    d = np.load(tmp_path / "recon.npz")
    np.testing.assert_array_equal(d["stage_warped"], stages["warped"])
    np.testing.assert_array_equal(d["face_ids"], face)
    np.testing.assert_allclose(np.median(d["corr_landmarks"]), sc["landmarks"].face_corr)
    assert d["err_warped"].shape == (len(face),) and d["faces"].shape == tpl.faces.shape
    assert not list(tmp_path.glob("*.part*"))

    # the HTML page draws the saved frame
    from vhr.recon.report import write_report

    (tmp_path / "seed1-smile-64").mkdir()
    (tmp_path / "recon.npz").rename(tmp_path / "seed1-smile-64" / "recon.npz")
    fr = dict(seed=1, expression="smile", seconds=3.0, landmark_source="file",
              scores={k: {a: getattr(v, a) for a in ("face_median", "face_p90", "face_corr", "back_median",
                                                      "back_corr")} for k, v in sc.items()})
    summary = dict(median_err_mm=0.5, p90_err_mm=1.0, corr_err_mm=0.7, landmark_only_mm=1.2, seconds=3.0,
                   final_stage="warped", config=dict(width=64))
    page = write_report(tmp_path, dict(summary=summary, frames=[fr])).read_text()
    assert "seed1-smile-64.png" in page and "median_err_mm=0.500" in page
    assert (tmp_path / "img" / "seed1-smile-64.png").stat().st_size > 1000


def test_evaluate_section_names():
    """Each configuration of ``vhr recon evaluate`` has its own results section and command."""
    from vhr.recon.evaluate import run_identity

    assert run_identity(False, {}) == ("recon", "vhr recon evaluate")
    assert run_identity(True, {}) == ("recon-fast", "vhr recon evaluate --fast")
    name, cmd = run_identity(True, {"seeds": (1, 2), "landmarks": "oracle", "baseline": False})
    assert name == "recon-fast-seeds-1_2-landmarks-oracle-no-baseline"
    assert cmd == "vhr recon evaluate --fast --seeds 1,2 --landmarks oracle --no-baseline"


def test_evaluate_writes_results_and_ends_with_key_line(tmp_path):
    """A tiny ``vhr recon evaluate``: results.json and its section of docs/results.md are
    written, and the key=value line is the last line of stdout and stderr together."""
    import json
    import os
    import re
    import subprocess
    import sys

    md = tmp_path / "results.md"
    env = dict(os.environ, VHR_RESULTS_MD=str(md), VHR_NO_PROGRESS="1")
    args = ["recon", "evaluate", "--out", str(tmp_path / "eval"), "--seeds", "5", "--expressions", "smile",
            "--width", "64", "--views", ",".join(map(str, VIEWS)), "--spp", "4", "--refine-budget", "0",
            "--iterations", "1", "--polish", "0", "--landmarks", "oracle"]
    p = subprocess.run([sys.executable, "-c", "import sys; from vhr.cli import main; sys.exit(main(sys.argv[1:]))",
                        *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-2000:]
    last = p.stdout.strip().splitlines()[-1]
    m = re.fullmatch(r"median_err_mm=([\d.]+) p90_err_mm=([\d.]+) corr_err_mm=([\d.]+) "
                     r"landmark_only_mm=([\d.]+) seconds=([\d.]+)", last)
    assert m, p.stdout[-2000:]
    rec = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert rec["name"].startswith("recon-") and "--refine-budget 0" in rec["command"]
    assert rec["summary"]["median_err_mm"] == float(m.group(1)) and rec["summary"]["seconds"] == float(m.group(5))
    assert {r["stage"] for r in rec["table"]} == {"landmarks", "warped"} and rec["frames"][0]["seed"] == 5
    assert f"vhr-results:{rec['name']} begin" in md.read_text()
    assert (tmp_path / "eval" / "report.html").is_file()


def test_evaluate_with_the_normal_fit(tmp_path):
    """A tiny ``vhr recon evaluate --capture gradients --final refined``: the normal fit is the
    refined stage, its baseline ``baseline-nf``, and the last line adds the warped stage's."""
    import json
    import os
    import re
    import subprocess
    import sys

    env = dict(os.environ, VHR_RESULTS_MD=str(tmp_path / "results.md"), VHR_NO_PROGRESS="1")
    args = ["recon", "evaluate", "--out", str(tmp_path / "eval"), "--seeds", "5", "--expressions", "smile",
            "--width", "64", "--views", ",".join(map(str, VIEWS)), "--spp", "4", "--iterations", "1", "--polish", "0",
            "--landmarks", "oracle", "--capture", "gradients", "--final", "refined"]
    p = subprocess.run([sys.executable, "-c", "import sys; from vhr.cli import main; sys.exit(main(sys.argv[1:]))",
                        *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-2000:]
    assert re.search(r" warped_median_mm=[\d.]+ warped_p90_mm=[\d.]+$", p.stdout.strip().splitlines()[-1]), p.stdout[-2000:]
    rec = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert {r["stage"] for r in rec["table"]} == {"landmarks", "warped", "refined", "baseline-nf"}
    assert rec["config"]["gradient_method"] == "normals"
    assert "NormalFitConfig(" in rec["config"]["normal_fit"] and rec["refined_better_frames"] in (0, 1)
    with np.load(tmp_path / "eval" / "seed5-smile-64" / "recon.npz") as z:
        assert not np.array_equal(z["stage_refined"], z["stage_warped"])
