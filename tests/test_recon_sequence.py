"""Whole performances (vhr.recon.sequence): the eyes and gaze of phase 5, the frame split of
the evaluation, and phases 2-5 on a tiny performance (plain loop vs Ray, resume, bad input)."""

from __future__ import annotations

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.recon.evaluate_sequence import split
from vhr.recon.sequence import SequenceConfig, eye_directions, finish, set_gaze
from vhr.subject.sequence import make_named_sequence


def _gt(n=8, seed=3):
    fr = make_named_sequence(seed, "default", n)
    g = [f.geometry(seed) for f in fr]
    return fr, np.stack([x[0] for x in g]), np.stack([x[1] for x in g])


def test_set_gaze_turns_each_eye_to_the_direction():
    fr, X, P = _gt(4)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(4, 2, 3)) * 0.3 + np.array([0.0, 0.0, 1.0])
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    Y = set_gaze(X, P, d)
    assert np.allclose(eye_directions(Y, P), d, atol=1e-9)
    from vhr.subject.template import PARTS, load_template

    t = load_template()
    skin = t.vertex_part == PARTS.index("skin")
    assert np.array_equal(Y[:, skin], X[:, skin])                       # only the eyes move
    for e, name in enumerate(("eye-l", "eye-r")):                       # rigidly, about the pivot
        vid = t.vertex_part == PARTS.index(name)
        assert np.allclose(np.linalg.norm(Y[:, vid] - P[:, e:e + 1], axis=-1),
                           np.linalg.norm(X[:, vid] - P[:, e:e + 1], axis=-1), atol=1e-12)


def test_eye_directions_follow_the_ground_truth_gaze():
    from vhr.subject.eyes import gaze_direction

    fr, X, P = _gt(6)
    gt = np.stack([[f.rotation @ gaze_direction(*f.gaze[e]) for e in (0, 1)] for f in fr])
    ang = np.degrees(np.arccos(np.clip((eye_directions(X, P) * gt).sum(-1), -1, 1)))
    assert ang.max() < 1.0, ang


def test_finish_smooths_the_gaze_and_keeps_the_skin():
    fr, X, P = _gt(10)
    rng = np.random.default_rng(1)
    tt = np.linspace(0, 1, 10)[:, None, None]      # a slow gaze in the head frame, then per-frame noise
    g = np.concatenate([0.2 * np.sin(2 * tt) + 0 * P[..., :1], 0.1 * tt + 0 * P[..., :1], 1 + 0 * P[..., :1]], -1)
    g /= np.linalg.norm(g, axis=-1, keepdims=True)
    g = np.einsum("tij,tej->tei", np.stack([f.rotation for f in fr]), g)
    X = set_gaze(X, P, g)
    noisy = g + rng.normal(0, 0.05, g.shape)
    Xn = set_gaze(X, P, noisy / np.linalg.norm(noisy, axis=-1, keepdims=True))
    from vhr.recon.sequence_pose import phase3, phase5
    from vhr.subject.template import PARTS, load_template

    t = load_template()
    w = (t.vertex_part == PARTS.index("skin")).astype(float)
    p3 = phase3(Xn, t.faces, t.vertices, eye_pivots=P, weights=w)
    seed = dict(pose_min_views=0, rigid_cut=None)        # the seed's phase 5 (no cameras here)
    raw, _, _ = finish(Xn, P, p3.personalized_template, SequenceConfig(gaze_sigma_frames=0.0, **seed))
    smooth, p5, _ = finish(Xn, P, p3.personalized_template, SequenceConfig(gaze_sigma_frames=1.5, **seed))

    def err(Y):
        piv = p5.world_pivots
        return np.degrees(np.arccos(np.clip((eye_directions(Y, piv) * g).sum(-1), -1, 1))).mean()

    assert err(smooth) < 0.8 * err(raw), (err(smooth), err(raw))
    skin = t.vertex_part == PARTS.index("skin")
    assert np.median(np.linalg.norm(smooth[:, skin] - X[:, skin], axis=-1)) < 1e-3   # the PCA keeps the face (m)
    # another source's gaze (e.g. phase 2's eyes): the final eyes look where it says
    other, _, _ = finish(Xn, P, p3.personalized_template, SequenceConfig(gaze_sigma_frames=0.0, **seed), gaze=g)
    assert err(other) < 0.5 * err(raw) and err(other) < 0.5, (err(other), err(raw))
    # pose weights on a patch move the pose only: the PCA still denoises every skin vertex
    patch = np.zeros_like(w)
    patch[np.flatnonzero(skin)[::4]] = 1.0
    _, p5p, _ = finish(Xn, P, p3.personalized_template, SequenceConfig(gaze_sigma_frames=0.0, **seed), weights=patch)
    ref = phase5(Xn, t.faces, p3.personalized_template, eye_pivots=P, weights=patch, pca_weights=w)
    assert np.array_equal(p5p.meshes, ref.meshes) and np.array_equal(p5p.rotations, ref.rotations)
    with pytest.raises(InputError, match="gaze"):
        finish(Xn, P, p3.personalized_template, SequenceConfig(**seed), gaze=g[:3])
    with pytest.raises(InputError, match="gaze_source"):
        SequenceConfig(gaze_source="phase3")


def test_split_is_disjoint_and_covers_every_frame():
    c, s = split(12)
    assert c == (1, 5, 9) and set(c) | set(s) == set(range(12)) and not set(c) & set(s)


def test_bad_config():
    with pytest.raises(InputError, match="gaze_sigma_frames"):
        SequenceConfig(gaze_sigma_frames=-1)
    with pytest.raises(InputError, match="variance"):
        SequenceConfig(variance_first=0)
    for bad in (-1, "all", 2.0, True):
        with pytest.raises(InputError, match="pose_min_views"):
            SequenceConfig(pose_min_views=bad)
    assert SequenceConfig(pose_min_views="auto").pose_min_views == "auto"


def test_pose_weights_keep_the_skin_the_cameras_see():
    from vhr.recon.evaluate import regions
    from vhr.recon.sequence import pose_weights
    from vhr.stage.presets import load_rig
    from vhr.subject.template import PARTS, load_template

    _, X, _ = _gt(3)
    cams = load_rig("mvs-12", width=64)
    skin = load_template().vertex_part == PARTS.index("skin")
    assert np.array_equal(pose_weights(X, cams, 0), skin.astype(float))
    w2, w3 = pose_weights(X, cams, 2), pose_weights(X, cams, 3)
    assert set(np.unique(w2)) <= {0.0, 1.0} and not (w2 > skin).any()
    assert (w3 <= w2).all() and 0 < w3.sum() < w2.sum() < skin.sum()
    for x in X:                                          # nothing that no camera sees, in any frame
        assert not w2[regions(x, cams)[1]].any()
    z = X[0][:, 2]                                       # the rig looks at the face, less at the back of the head
    back, front = z < np.percentile(z[skin], 10), z > np.percentile(z[skin], 90)
    assert w2[skin & back].mean() < 0.5 < w2[skin & front].mean()
    with pytest.raises(InputError, match="min_views"):
        pose_weights(X, cams, 99)
    with pytest.raises(InputError, match="cameras"):
        finish(X, np.zeros((3, 2, 3)), X[0], SequenceConfig(pose_min_views=2))
    with pytest.raises(InputError, match="cameras"):
        finish(X, np.zeros((3, 2, 3)), X[0], SequenceConfig())      # "auto" needs the rig too


# ----------------------------------------------------------------------------- phases 2-5 on a tiny performance
@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from vhr.recon.performance import write_performance

    root = tmp_path_factory.mktemp("tiny-seq")
    return write_performance(root / "perf", 3, "default", 3, width=96, views=(1, 2, 3), spp=2, texture_res=64,
                             cluster="none", show_progress=False)


def _cfg():
    from vhr.recon.pipeline import PipelineConfig

    return SequenceConfig(frame=PipelineConfig(iterations=1, polish=0))


@pytest.mark.slow   # Ray's workers load vhr and Mitsuba first (about a minute on 2 cores); map_frames's own
def test_ray_gives_the_plain_loops_meshes(tiny, tmp_path):   # Ray-vs-loop test is in the default suite
    from vhr.recon.frames_parallel import map_frames
    from vhr.recon.sequence import FrameJob, read_frame_result

    out = {}
    for cluster in ("none", "local"):
        d = tmp_path / cluster
        map_frames(FrameJob(str(tiny.path), str(d), _cfg().frame), range(3), out_dir=d, cluster=cluster, workers=2,
                   show_progress=False)
        out[cluster] = np.stack([read_frame_result(d / f"{i:04d}")[0] for i in range(3)])
    assert np.array_equal(out["none"], out["local"])


def test_run_sequence_resumes_and_loses_nothing(tiny, tmp_path):
    import shutil

    from vhr.recon.sequence import run_sequence

    res = run_sequence(tiny.path, tmp_path / "rec", _cfg(), cluster="none", show_progress=False)
    assert res.vertices.shape == (3, *tiny.ground_truth_vertices(0).shape)
    assert (tmp_path / "rec" / "meshes" / "0002.obj").is_file() and (tmp_path / "rec" / "sequence.npz").is_file()
    import json

    from vhr.recon.sequence import auto_min_views, views_in_every_frame

    # "auto" pose weights, resolved on the phase-4 meshes and recorded (3 views: at most 2)
    assert res.pose_min_views == auto_min_views(views_in_every_frame(res.stages["phase4"], tiny.cameras), 3)
    assert json.loads((tmp_path / "rec" / "poses.json").read_text())["pose_min_views"] == res.pose_min_views
    k = res.template_index
    other = next(i for i in range(3) if i != k)
    keep = next(i for i in range(3) if i not in (k, other))
    kept = tmp_path / "rec" / "phase4" / f"{keep:04d}" / "result.npz"
    stamp = kept.stat().st_mtime_ns
    shutil.rmtree(tmp_path / "rec" / "phase4" / f"{other:04d}")           # as if killed before it finished
    again = run_sequence(tiny.path, tmp_path / "rec", _cfg(), cluster="none", show_progress=False)
    assert kept.stat().st_mtime_ns == stamp                                   # a finished frame is not redone
    assert (tmp_path / "rec" / "phase4" / f"{other:04d}" / "result.npz").is_file()
    assert np.allclose(again.vertices, res.vertices)
    # another phase 3 (the seed's registration) in the same folder: phase 4 is redone from it,
    # never mixed with frames warped from the first run's estimates
    from dataclasses import replace

    seed_cfg = replace(_cfg(), rigid_cut=None, pose_min_views=0)
    redo = run_sequence(tiny.path, tmp_path / "rec", seed_cfg, cluster="none", show_progress=False)
    fresh = run_sequence(tiny.path, tmp_path / "fresh", seed_cfg, cluster="none", show_progress=False)
    assert not np.array_equal(fresh.stages["phase3"], res.stages["phase3"])
    assert np.array_equal(redo.stages["phase4"], fresh.stages["phase4"])
    assert np.array_equal(redo.vertices, fresh.vertices)
    from vhr.recon.pipeline import PipelineConfig

    with pytest.raises(InputError, match="other frame"):      # other settings would mix two runs' frames
        run_sequence(tiny.path, tmp_path / "rec", SequenceConfig(frame=PipelineConfig(iterations=2, polish=0)),
                     cluster="none", show_progress=False)


def test_sequence_cli_bad_input(tiny, tmp_path, capsys):
    import vhr.cli

    rc = vhr.cli.main(["recon", "sequence", "--performance", str(tiny.path), "--template", str(tmp_path / "nope"),
                       "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--template" in err[0]
    rc = vhr.cli.main(["recon", "sequence", "--performance", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "performance" in err[0]
    assert not (tmp_path / "o" / "sequence.npz").exists()
    for flag, value, valid in (("--rigid-cut", "0", "'none'"), ("--rigid-cut", "off", "'none'"),
                               ("--pose-min-views", "-1", "'auto'"), ("--pose-min-views", "most", "'auto'")):
        with pytest.raises(SystemExit) as e:     # argparse's type check
            vhr.cli.main(["recon", "sequence", "--performance", str(tiny.path), flag, value,
                          "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err.strip().splitlines()
        assert e.value.code == 2 and len(err) == 1 and flag in err[0] and valid in err[0], err


def test_straight_gaze_is_the_true_gaze_angle():
    from types import SimpleNamespace

    from vhr.recon.evaluate_sequence import straight_gaze_deg

    perf = SimpleNamespace(n_frames=2, gaze_deg=np.array([[[0.0, 0.0], [0.0, 0.0]], [[10.0, 0.0], [0.0, -7.0]]]))
    assert np.allclose(straight_gaze_deg(perf), [[0.0, 0.0], [10.0, 7.0]], atol=1e-9)


def test_pose_view_options_keep_enough_skin():
    """The pose-weight options a rig reaches: 0 always, k only while >= MIN_POSE_VERTICES
    skin vertices face k cameras in every frame (non-skin vertices do not count)."""
    from vhr.recon.sequence import (
        MIN_POSE_VERTICES,
        POSE_MIN_VIEWS,
        auto_min_views,
        pose_view_options,
    )
    from vhr.subject.template import PARTS, load_template

    tpl = load_template()
    skin = np.flatnonzero(tpl.vertex_part == PARTS.index("skin"))
    other = np.flatnonzero(tpl.vertex_part != PARTS.index("skin"))
    views = np.zeros(len(tpl.vertex_part), int)
    views[skin[:MIN_POSE_VERTICES]] = 5                 # exactly enough skin at 5 views
    views[skin[MIN_POSE_VERTICES:2 * MIN_POSE_VERTICES - 1]] = 6   # one short of enough at 6
    views[other] = 12                                    # the eyes and teeth do not count
    assert pose_view_options(views) == tuple(k for k in POSE_MIN_VIEWS if k <= 5)
    assert pose_view_options(np.zeros_like(views)) == (0,)
    # "auto": the largest option within two thirds of the rig, rounded up
    assert auto_min_views(views, 12) == 5 and auto_min_views(views, 6) == 4 and auto_min_views(views, 7) == 5
    assert auto_min_views(views, 3) == 2 and auto_min_views(np.zeros_like(views), 12) == 0
    views[skin] = 12
    assert auto_min_views(views, 12) == 8 and auto_min_views(views, 6) == 4 and auto_min_views(views, 1) == 0


def test_marker_seconds_add_up_the_frames_own_times(tmp_path):
    """The tracking baseline's cost is read from its frames' markers, so a rescored run keeps it."""
    import json

    from vhr.recon.evaluate_sequence import _marker_seconds

    for k, sec in (("0001", 12.5), ("0002", 30.0)):
        (tmp_path / k).mkdir()
        (tmp_path / k / "report.json").write_text(json.dumps({"seconds": sec, "timings": {}}))
    (tmp_path / "0003").mkdir()                          # a frame not finished: no marker yet
    assert _marker_seconds(tmp_path) == 42.5 and _marker_seconds(tmp_path / "none") == 0.0


def test_sequence_cli_help_states_the_config_defaults(capsys):
    """`vhr recon sequence` leaves the phase-5 defaults to SequenceConfig; its help must say them."""
    import vhr.cli
    from vhr.recon.sequence import AUTO, RIGID_CUT_M

    assert SequenceConfig().rigid_cut == RIGID_CUT_M and SequenceConfig().pose_min_views == AUTO
    with pytest.raises(SystemExit):
        vhr.cli.main(["recon", "sequence", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"default {RIGID_CUT_M}" in text and f"default '{AUTO}'" in text
