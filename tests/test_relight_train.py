"""The semi-supervised schedule of section 5.2.3: phases, checkpoints, bit-exact resume."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from vhr.errors import InputError  # noqa: E402
from vhr.relight.losses import EfficientNetFeatures, RelightLoss  # noqa: E402
from vhr.relight.render_layer import RelightRenderer, relight_torch  # noqa: E402
from vhr.relight.train import TrainConfig, TrainData, phase_of_epoch, run_training  # noqa: E402
from vhr.relight.unet import UNet, UNetConfig  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch):
    torch.set_num_threads(1)
    monkeypatch.setenv("VHR_NO_PROGRESS", "1")


@pytest.fixture(scope="module")
def extractor():
    return EfficientNetFeatures(layers=(0, 2))


def _data(c=41, e=2, t=3, h=32, w=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    olat = torch.rand(e, c, 3, h, w, generator=g) * 0.8
    weights = torch.rand(c, 3, generator=g) / c
    mask = torch.zeros(e, h, w)
    mask[:, h // 8:-(h // 8), w // 5:-(w // 5)] = 1
    vmask = torch.zeros(t, h, w)
    vmask[:, h // 10:-(h // 6), w // 6:-(w // 4)] = 1
    assert mask.sum() > 0 and (t == 0 or vmask.sum() > 0)
    video = relight_torch(torch.rand(t, c, 3, h, w, generator=g) * 0.8, weights)
    data = TrainData(olat, relight_torch(olat, weights), mask, video, vmask)
    return data, weights


def test_seed_schedule_phases():
    cfg = TrainConfig()
    phases = [phase_of_epoch(e, cfg) for e in range(cfg.epochs)]
    assert phases[:100] == ["supervised"] * 100 and phases[100:104] == ["video"] * 4
    assert phases[104] == "supervised"
    assert phases.count("video") == 40 and phases.count("supervised") == 1000
    assert cfg.lr == 1e-3 and cfg.betas == (0.9, 0.999)


_run_cb = None     # set by the SIGKILL test's child process


def _run(tmp, data, weights, cfg, extractor, resume=False, stop_at=None):
    torch.manual_seed(123)                       # model init, independent of cfg.seed
    model = UNet(UNetConfig(depth=3, base_width=4, max_width=8, out_conditions=41))
    loss = RelightLoss(RelightRenderer(weights, backend=cfg.render_backend), extractor)

    def stop(done, record):
        if _run_cb is not None:
            _run_cb(done, record)
        if stop_at is not None and done == stop_at:
            raise KeyboardInterrupt(f"killed after epoch {done}")

    res = run_training(model, data, weights, cfg, checkpoint_dir=tmp, resume=resume,
                       loss=loss, on_epoch_end=stop)
    return model, res


RESUME_CFG = dict(epochs=6, supervised_epochs=2, video_epochs=1, checkpoint_every=3, seed=5,
                  render_backend="drjit")


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, extractor):
    data, weights = _data()
    full, res = _run(tmp_path_factory.mktemp("full"), data, weights, TrainConfig(**RESUME_CFG),
                     extractor)
    return full.state_dict(), res.history


def test_sigkilled_process_resumes_bit_identical(tmp_path, extractor, uninterrupted):
    """A real SIGKILL of the training process right after epoch 4 (checkpoint after 3)."""
    import os
    import subprocess
    import sys

    code = f"""
import os, signal, sys, torch
torch.set_num_threads(1)
sys.path.insert(0, {os.path.dirname(__file__)!r})
import test_relight_train as t
from vhr.relight.losses import EfficientNetFeatures
from vhr.relight.train import TrainConfig
def kill(done, record):
    if done == 4:
        os.kill(os.getpid(), signal.SIGKILL)
t._run_cb = kill
data, weights = t._data()
t._run({str(tmp_path)!r}, data, weights, TrainConfig(**t.RESUME_CFG),
       EfficientNetFeatures(layers=(0, 2)), stop_at=-1)
"""
    env = dict(os.environ, VHR_NO_PROGRESS="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env=env)
    assert out.returncode == -9, (out.returncode, out.stderr[-2000:])
    assert torch.load(tmp_path / "last.pt", weights_only=True)["epochs_done"] == 3
    data, weights = _data()
    resumed, res = _run(tmp_path, data, weights, TrainConfig(**RESUME_CFG), extractor,
                        resume=True)
    ref_state, ref_hist = uninterrupted
    for k, v in resumed.state_dict().items():
        assert torch.equal(v, ref_state[k]), k
    assert res.history == ref_hist


def test_killed_and_resumed_run_is_bit_identical(tmp_path, extractor, uninterrupted):
    data, weights = _data()
    cfg = TrainConfig(**RESUME_CFG)
    sa, hist_full = uninterrupted
    assert [r["phase"] for r in hist_full] == ["supervised", "supervised", "video"] * 2
    # kill after epoch 5: the last checkpoint is after epoch 3, so epochs 4, 5 are redone
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path / "b", data, weights, cfg, extractor, stop_at=5)
    ck = torch.load(tmp_path / "b" / "last.pt", weights_only=True)
    assert ck["epochs_done"] == 3 and ck["next_phase"] == "supervised"
    assert set(ck["rng"]) == {"torch", "numpy", "python", "shuffle"}
    assert set(ck) >= {"model", "optimizer", "epochs_done", "phase", "train_config"}
    resumed, res_b = _run(tmp_path / "b", data, weights, cfg, extractor, resume=True)
    sb = resumed.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    assert res_b.history == hist_full
    # the run trained (weights moved) and a fresh model differs: the comparison can fail
    torch.manual_seed(123)
    fresh = UNet(UNetConfig(depth=3, base_width=4, max_width=8, out_conditions=41)).state_dict()
    assert not torch.equal(fresh["head.weight"], sa["head.weight"])
    # resuming with a different setting is refused
    with pytest.raises(InputError, match="lr"):
        _run(tmp_path / "b", data, weights,
             TrainConfig(epochs=7, supervised_epochs=2, video_epochs=1, checkpoint_every=3,
                         seed=5, lr=2e-3), extractor, resume=True)


def test_training_reduces_the_loss():
    data, weights = _data(c=4, e=2, t=2, h=8, w=8, seed=1)
    torch.manual_seed(0)
    model = UNet(UNetConfig(depth=2, base_width=8, max_width=8, out_conditions=4))
    loss = RelightLoss(RelightRenderer(weights, backend="torch"), extractor=False)
    cfg = TrainConfig(epochs=40, supervised_epochs=9, video_epochs=1, lr=1e-2, seed=0)
    res = run_training(model, data, weights, cfg, loss=loss, show_progress=False)
    sup = [r["loss"] for r in res.history if r["phase"] == "supervised"]
    assert sup[-1] < 0.7 * sup[0], (sup[0], sup[-1])   # measured 0.90 -> 0.53


def test_bad_inputs():
    data, weights = _data(c=4, e=1, t=0, h=8, w=8)
    model = UNet(UNetConfig(depth=2, base_width=2, max_width=2, out_conditions=4))
    with pytest.raises(InputError, match="'data.video'"):
        run_training(model, data, weights, TrainConfig(epochs=1))
    with pytest.raises(InputError, match="'model'"):
        run_training(UNet(UNetConfig(depth=2, base_width=2, max_width=2, out_conditions=5)),
                     data, weights, TrainConfig(epochs=1, video_epochs=0))
    with pytest.raises(InputError, match="'exemplar_mask'"):
        TrainData(data.exemplar_olat, data.exemplar_input, data.exemplar_mask[:, :4])
    with pytest.raises(InputError, match="'betas'"):
        TrainConfig(betas=(0.9, 1.0))


def test_ema_update_known_answer():
    from vhr.relight.train import _ema_update

    torch.manual_seed(0)
    cfg = UNetConfig(depth=2, base_width=2, max_width=2, out_conditions=4)
    a, m = UNet(cfg), UNet(cfg)
    for b in m.buffers():
        b.add_(3) if b.is_floating_point() else b.fill_(7)
    before = {k: v.clone() for k, v in a.state_dict().items()}
    _ema_update(a, m, 0.75)
    for k, v in a.state_dict().items():
        want = m.state_dict()[k] if not v.is_floating_point() else 0.75 * before[k] + 0.25 * m.state_dict()[k]
        assert torch.allclose(v, want, atol=1e-7), k


def _ema_run(tmp, stop_at=None, resume=False, ema=0.9):
    data, weights = _data(c=4, e=2, t=2, h=8, w=8, seed=1)
    torch.manual_seed(0)
    model = UNet(UNetConfig(depth=2, base_width=4, max_width=4, out_conditions=4))
    loss = RelightLoss(RelightRenderer(weights, backend="torch"), extractor=False)
    cfg = TrainConfig(epochs=6, supervised_epochs=2, video_epochs=1, lr=1e-2, seed=0, checkpoint_every=3, ema=ema)

    def stop(done, record):
        if done == stop_at:
            raise KeyboardInterrupt

    res = run_training(model, data, weights, cfg, checkpoint_dir=tmp, resume=resume, loss=loss,
                       on_epoch_end=stop, show_progress=False)
    return model, res


def test_weight_average_resumes_bit_identical_and_is_the_product(tmp_path):
    from vhr.relight.unet import load_unet

    model, ref = _ema_run(tmp_path / "a")
    avg = ref.averaged
    assert avg is not None and avg is not model
    # the average lags the weights: it is not the trained model, nor the start
    assert not torch.equal(avg.state_dict()["head.weight"], model.state_dict()["head.weight"])
    final = load_unet(tmp_path / "a" / "final.pt").state_dict()
    for k, v in avg.state_dict().items():
        assert torch.equal(final[k], v), k
    with pytest.raises(KeyboardInterrupt):
        _ema_run(tmp_path / "b", stop_at=5)            # last checkpoint after epoch 3
    ck = torch.load(tmp_path / "b" / "last.pt", weights_only=True)
    assert ck["ema_steps"] == 6 and "averaged" in ck   # 3 epochs of 2 steps
    _, res = _ema_run(tmp_path / "b", resume=True)
    for k, v in avg.state_dict().items():
        assert torch.equal(res.averaged.state_dict()[k], v), k
    # without an average nothing is averaged, and a checkpoint from before the field resumes
    _, plain = _ema_run(tmp_path / "c", ema=0.0)
    assert plain.averaged is None
    ck = torch.load(tmp_path / "c" / "last.pt", weights_only=True)
    assert "averaged" not in ck
    del ck["train_config"]["ema"]
    torch.save(ck, tmp_path / "c" / "last.pt")
    _ema_run(tmp_path / "c", ema=0.0, resume=True)     # no InputError: a missing field is its default
    with pytest.raises(InputError, match="'ema'"):
        TrainConfig(ema=1.0)


def test_shifted_moves_and_zero_fills():
    from vhr.relight.train import shifted

    x = torch.arange(1.0, 17.0).reshape(1, 4, 4)
    assert torch.equal(shifted(x, 0, 0), x)
    y = shifted(x, 1, -2)
    assert torch.equal(y[0, 1:, :2], x[0, :3, 2:]) and y[0, 0].abs().sum() == 0 and y[0, :, 2:].abs().sum() == 0
    assert torch.equal(shifted(shifted(x, -1, 2), 1, -2)[0, 1:, :2], x[0, 1:, :2])


def test_shifted_training_resumes_bit_identical_and_differs(tmp_path):
    """Random shifts (drawn from the checkpointed shuffling generator): a killed run resumes to
    the same weights; the shifts change the result, so the comparison can fail."""
    data, weights = _data(c=4, e=2, t=2, h=8, w=8, seed=1)
    loss = RelightLoss(RelightRenderer(weights, backend="torch"), extractor=False)

    def run(tmp, shift, stop_at=None, resume=False):
        torch.manual_seed(0)
        model = UNet(UNetConfig(depth=2, base_width=4, max_width=4, out_conditions=4))
        cfg = TrainConfig(epochs=6, supervised_epochs=2, video_epochs=1, lr=1e-2, seed=0, checkpoint_every=3,
                          shift_px=shift)

        def stop(done, record):
            if done == stop_at:
                raise KeyboardInterrupt

        run_training(model, data, weights, cfg, checkpoint_dir=tmp, resume=resume, loss=loss,
                     on_epoch_end=stop, show_progress=False)
        return model.state_dict()

    ref = run(tmp_path / "a", 2)
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "b", 2, stop_at=5)
    res = run(tmp_path / "b", 2, resume=True)
    assert all(torch.equal(ref[k], res[k]) for k in ref)
    plain = run(tmp_path / "c", 0)
    assert not torch.equal(plain["head.weight"], ref["head.weight"])
    with pytest.raises(InputError, match="shift_px"):
        TrainConfig(shift_px=-1)
