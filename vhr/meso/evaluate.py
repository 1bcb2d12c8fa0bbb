"""Training and evaluation of the mesoscopic pipeline on rendered digital humans (seed 4.7).

Protocol (choices the seed leaves open are stated here):

* **Window**: every map is cropped to one square window around the face (MakeHuman's face
  region of the shared UV atlas, ``res / 2`` texels a side); metrics count the texels of
  the window that are skin, in the face region, seen by the rig with a best cosine of at
  least 0.5 (``eval`` mask), and the pigment-only texels among them (``pigment`` mask).
* **Input / output**: the network input is the window of the extracted texture
  area-downsampled by the super-resolution factor ``scale`` (4 in the seed: 1K -> 4K);
  every method outputs the displacement at the window's full resolution, compared with
  the subject's exact ground truth (mm).
* **Methods**: ``full`` (Texture2Disp's two branches at the input size, D_L bicubic, D_H
  by the patch SR network with quilting, :func:`vhr.meso.infer`); ablations ``no_sr``
  (D_H bicubic instead of the SR network) and ``single`` (one pix2pix branch trained on
  the unseparated displacement, bicubic up); baselines ``dark_is_deep`` (Beeler et al.:
  scale and high-pass size fitted on the training set for the evaluation's own metric, the
  L1 at the output resolution: :func:`fit_dark_is_deep`) and
  ``darker_is_deeper`` (seed 3.3.6: wrinkle map from the texture minus the identity's
  neutral texture, plus a high-pass; both scales fitted on the training set), all from the
  same downsampled input texture, upsampled bicubically; references ``zero`` (no detail)
  and ``train_mean`` (the per-texel mean training displacement: the atlas is shared, so
  it knows where folds usually are); oracles (ground truth, not methods: what a perfect
  prediction of some of the subject's detail components would score, :func:`oracle_predictions`):
  ``oracle_wrinkles`` knows the wrinkles and raised moles exactly and nothing of the pores
  and creases (sub-texel at a 512 atlas), ``oracle_input_res`` knows the exact displacement
  at the network's input resolution (area-downsampled, then bicubic up like ``no_sr``): what
  the input's texel grid can hold at all.
* **Metrics**: L1 (mm) overall and on pigment-only texels; per band (each prediction
  split by the subject's own Gaussian, 29 taps at 4K scaled to the atlas resolution);
  normal-map angular error (degrees, :func:`vhr.meso.emboss.normal_map` with the face's
  median texel size in mm).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from vhr.errors import InputError, check

MODEL_KIND = "vhr.meso.model"
SIGMA_4K = 0.3 * ((29 - 1) * 0.5 - 1) + 0.8  # OpenCV's sigma of the seed's 29-tap kernel (skin.split_bands)
METHODS = ("full", "no_sr", "single", "dark_is_deep", "darker_is_deeper", "zero", "train_mean")
ORACLES = ("oracle_wrinkles", "oracle_input_res")


@dataclass(frozen=True)
class Settings:
    """Model and training settings of :func:`train_model` / :func:`evaluate`.

    Attributes
    ----------
    scale: super-resolution factor (input = window / scale).
    t2d_epochs: pix2pix epochs; t2d_width: ``ngf`` of the small U-Net; t2d_batch: pairs per step
        (1 in pix2pix; instance norm makes larger batches only average the gradients).
    t2d_crop, t2d_flip: pix2pix's random jitter (random ``t2d_crop`` windows of the input
        maps, left-right mirroring; :class:`vhr.meso.train.T2DTrainConfig`); None: whole maps.
    t2d_low_scale_mm: the sigmoid scale of the D_L encoding (4.6): the medium band of the
        rendered subjects spans about +-1 mm, with most texels within +-0.1 mm; 0.25 mm keeps
        the network's resolution there (1 mm: D_L +-0.03 mm is +-0.0075 of the sigmoid).
    t2d_lambda_l1: weight of pix2pix's L1 term against the adversarial one (100 in pix2pix).
    t2d_lr: Adam's learning rate (2e-4 in pix2pix).
    sr_epochs, sr_steps, sr_batch: SR training; sr_patch, sr_overlap: low-res patch grid.
    seed: seeds the networks and the data order.
    prior: the networks learn the residual from the training set's per-texel mean
        displacement, low-passed to the input's texel size (the "atlas prior", stored in the
        bundle and added back at inference; the mean's finer detail is the training
        identities' own pores, which cost L1 on others).
        The seed relies on the shared UV space for this ("the displacement data
        parameterized in a common 2D texture space ... helps the network to encapsulate the
        geometric characteristics of each facial region", 4.3); our small CPU U-Nets
        (instance norm, random crops) did not learn where the folds sit: they tied the
        zero map while ``train_mean`` beat both, so the prior is handed to them.
    """

    scale: int = 4
    t2d_epochs: int = 200
    t2d_width: int = 16
    t2d_batch: int = 1
    t2d_crop: int | None = None
    t2d_flip: bool = False
    t2d_low_scale_mm: float = 0.25
    t2d_lambda_l1: float = 100.0
    t2d_lr: float = 2e-4
    sr_epochs: int = 40
    sr_steps: int = 100
    sr_batch: int = 16
    sr_patch: int = 32
    sr_overlap: int = 8
    seed: int = 0
    prior: bool = True

    @staticmethod
    def fast() -> "Settings":
        """``vhr meso evaluate --fast``: a small U-Net (``ngf`` 16) trained for 400 epochs
        (1600 steps of 3 whole 128 x 128 inputs, mirrored at random) at Adam lr 1e-3, the L1
        term weighted 1000 (the adversarial term at 100 made a few-epoch network hallucinate
        medium-band detail that costs L1), SR x2. The earlier 30 epochs of 64 x 64 crops at
        lr 2e-4 (120 steps) left the network at the atlas prior: on the --fast data it scored
        exactly ``train_mean`` (L1 0.0117 mm), against 0.0092-0.0098 now (two runs from
        scratch: Mitsuba's threaded renders differ by 2e-7 between runs, and the GAN's 1600
        steps amplify that)."""
        return Settings(scale=2, t2d_epochs=400, t2d_width=16, t2d_batch=3, t2d_crop=None, t2d_flip=True,
                        t2d_lambda_l1=1000.0, t2d_lr=1e-3, sr_epochs=12, sr_steps=40, sr_batch=8, sr_patch=16,
                        sr_overlap=4)

    @staticmethod
    def evaluation() -> "Settings":
        """The default ``vhr meso evaluate`` (96 training samples at a 1K atlas): the --fast
        networks for 60 epochs (1920 steps of 3 whole 256 x 256 inputs), SR x2. The input
        texel has to be fine: on the --fast held-out frames (seeds 4, 5), the exact map at the
        input resolution (``oracle_input_res``) scores 0.0111 mm with 64 x 64 inputs (512
        atlas, x4), 0.0077 with 128 x 128 (512, x2), 0.0080 with 128 x 128 (1K, x4) and
        0.0054 with 256 x 256 (1K, x2), against 0.0130 for the zero map. The seed's x4 at this
        input texel would need a 2K atlas: hours of rendering and training on 2 cores.
        :func:`vhr.meso.ceiling.texel_ceiling` (``vhr meso ceiling``) gives the same bound for
        any atlas and factor without rendering. This is also ``vhr meso train``'s default."""
        return replace(Settings.fast(), t2d_epochs=60)


def _torch():
    from vhr.meso.texture2disp import _torch as t

    return t()


def face_window(face: np.ndarray, side: int | None = None) -> tuple[int, int, int]:
    """(row0, col0, side) of a square window centred on the face region's bounding box."""
    res = face.shape[0]
    side = res // 2 if side is None else int(side)
    r, c = np.nonzero(face)
    check(len(r) > 0, "face_window()", "face", "a non-empty face mask", 0)
    cr, cc = (r.min() + r.max() + 1) // 2, (c.min() + c.max() + 1) // 2
    r0 = int(np.clip(cr - side // 2, 0, res - side))
    c0 = int(np.clip(cc - side // 2, 0, res - side))
    return r0, c0, side


def area_down(img: np.ndarray, factor: int) -> np.ndarray:
    """Box downsampling by an integer factor (H, W multiples of it)."""
    a = np.asarray(img, dtype=np.float32)
    if factor == 1:
        return a.copy()
    H, W = a.shape[:2]
    sh = (H // factor, factor, W // factor, factor) + a.shape[2:]
    return a.reshape(sh).mean(axis=(1, 3), dtype=np.float64).astype(np.float32)


def bands(d: np.ndarray, atlas_res: int) -> tuple[np.ndarray, np.ndarray]:
    """(medium, high) of a displacement window with the subject's split (29 taps at 4K scaled)."""
    import cv2

    sigma = SIGMA_4K * atlas_res / 4096.0
    d = np.asarray(d, dtype=np.float32)
    med = cv2.GaussianBlur(d, (0, 0), sigma, borderType=cv2.BORDER_REFLECT) if sigma > 0.05 else d.copy()
    return med, d - med


def normalize_texture(tex: np.ndarray) -> np.ndarray:
    """Textures are radiance under a unit flat light (about the albedo): clip to [0, 1]."""
    return np.clip(np.asarray(tex, dtype=np.float32), 0.0, 1.0)


def load_split(ds, split: str, scale: int, window=None) -> dict:
    """Arrays of one split, cropped to the face window: inputs at window/scale, targets at window."""
    names = ds.names(split)
    check(len(names) > 0, "load_split()", "split", f"a split with samples ('{split}' is empty)", split)
    out = {k: [] for k in ("tex_in", "tex", "total", "medium", "high", "eval", "pigment", "seed", "expression",
                           "name")}
    mm = []
    for e in ds.entries(split):
        s = ds.load(e["name"])
        if window is None:
            window = face_window(s["face"])
        r0, c0, side = window
        win = (slice(r0, r0 + side), slice(c0, c0 + side))
        tex = normalize_texture(s["texture"][win])
        ev = s["skin"] & s["face"] & s["seen"] & (s["best_cos"].astype(np.float32) >= 0.5)
        out["tex"].append(tex)
        out["tex_in"].append(area_down(tex, scale))
        out["total"].append(s["disp_total"][win])
        out["medium"].append(s["disp_medium"][win])
        out["high"].append(s["disp_high"][win])
        out["eval"].append(ev[win])
        out["pigment"].append((ev & s["pigment"])[win])
        out["seed"].append(e["seed"])
        out["expression"].append(e["expression"])
        out["name"].append(e["name"])
        mm.append(float(s["mm_per_texel"]))
    for k in ("tex_in", "tex", "total", "medium", "high", "eval", "pigment"):
        out[k] = np.stack(out[k])
    out["window"] = window
    out["mm_per_texel"] = float(np.median(mm))
    out["atlas_res"] = ds.res
    return out


# ----------------------------------------------------------------------------- training
def _sr_config(st: Settings, n_in: int):
    from vhr.meso.superres import SRConfig

    patch = min(st.sr_patch, n_in)
    return SRConfig(scale=st.scale, widths=(32, 16), patch=patch, overlap=min(st.sr_overlap, patch // 4))


def _t2d_config(st: Settings):
    from vhr.meso.texture2disp import T2DConfig

    return T2DConfig(depth=4, ngf=st.t2d_width, max_width=8 * st.t2d_width, ndf=8, n_disc_layers=2, dropout=0.0,
                     encoding_low_scale_mm=st.t2d_low_scale_mm, lambda_l1=st.t2d_lambda_l1)


def _hr_split_size(scale: int) -> int:
    k = 3 * scale
    return k + 1 if k % 2 == 0 else k


def train_model(data: dict, out, st: Settings, single: bool = False) -> dict:
    """Train Texture2Disp (+ SR unless ``single``) on a :func:`load_split` dict; save a bundle.

    Resumable: the loops checkpoint every epoch beside ``out`` (``<out>.t2d.train``,
    ``<out>.sr.train``); a rerun continues them. ``single``: the ablation, one branch on
    the unseparated displacement (split size 1: D_L = D, D_H = 0), no SR network.
    Returns the bundle's metadata.
    """
    from vhr.io.atomic import atomic_path
    from vhr.meso import separation, superres, texture2disp, train

    torch = _torch()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    n_in = data["tex_in"].shape[1]
    prior = np.zeros(data["total"].shape[1:], np.float32)
    if st.prior:   # the mean's detail finer than an input texel is the training identities' pores: left out
        prior = separation.split(data["total"].mean(0).astype(np.float32), _hr_split_size(st.scale)).low
    target = data["total"] - prior
    disp_in = area_down(target.transpose(1, 2, 0), st.scale).transpose(2, 0, 1)
    cfg = _t2d_config(st)
    net = texture2disp.build(cfg, seed=st.seed)
    tcfg = train.T2DTrainConfig(epochs=st.t2d_epochs, seed=st.seed, split_size=1 if single else 3,
                                 batch_size=st.t2d_batch, crop=st.t2d_crop, flip=st.t2d_flip, lr=st.t2d_lr)
    t0 = time.perf_counter()
    hist = train.train_texture2disp(net, data["tex_in"], disp_in, tcfg, checkpoint=f"{out}.t2d.train")
    payload = {"kind": MODEL_KIND, "format": 1, "single": bool(single), "settings": asdict(st),
               "input_size": int(n_in), "output_size": int(n_in * st.scale), "window": list(data["window"]),
               "atlas_res": int(data["atlas_res"]), "mm_per_texel": data["mm_per_texel"],
               "prior_mm": torch.from_numpy(prior),
               "t2d": {"config": asdict(cfg), "state": net.state_dict()}, "t2d_history": hist[-1:] if hist else []}
    if not single:
        scfg = _sr_config(st, n_in)
        sr = superres.build(scfg, seed=st.seed)
        size = _hr_split_size(st.scale)
        maps = [cfg.encoding.encode_high(separation.split(d, size).high) for d in target]
        scfg_t = train.SRTrainConfig(epochs=st.sr_epochs, steps_per_epoch=st.sr_steps, batch_size=st.sr_batch,
                                     seed=st.seed)
        shist = train.train_superres(sr, maps, scfg_t, checkpoint=f"{out}.sr.train")
        payload["sr"] = {"config": asdict(scfg), "state": sr.state_dict()}
        payload["sr_history"] = shist[-1:] if shist else []
    payload["train_s"] = time.perf_counter() - t0
    with atomic_path(out) as tmp:
        torch.save(payload, tmp)
    return {k: v for k, v in payload.items() if k not in ("t2d", "sr", "prior_mm")}


@dataclass(eq=False)
class Model:
    """A loaded :func:`train_model` bundle."""

    t2d: object
    sr: object | None
    meta: dict

    @property
    def input_size(self) -> int:
        return int(self.meta["input_size"])

    @property
    def output_size(self) -> int:
        return int(self.meta["output_size"])

    @property
    def prior(self) -> np.ndarray:
        """(output_size, output_size) mm: the atlas prior added to the networks' output
        (:attr:`Settings.prior`; zeros for a model trained without it)."""
        return self.meta["prior_mm"]

    def predict(self, texture_in: np.ndarray, use_sr: bool = True, timings: dict | None = None) -> np.ndarray:
        """(n, n, 3) input texture -> (n scale, n scale) total displacement (mm)."""
        from vhr.meso import infer, resize, texture2disp

        tex = np.asarray(texture_in, dtype=np.float32)
        check(tex.ndim == 3 and tex.shape[2] == 3, "Model.predict()", "texture", "an (H, W, 3) texture", tex.shape)
        check(tex.shape[:2] == (self.input_size, self.input_size), "Model.predict()", "texture",
              f"{self.input_size}x{self.input_size} texels (the model's input size)", tex.shape[:2])
        if self.sr is not None and use_sr:
            net = infer(tex, self.t2d, self.sr, out_size=self.output_size, timings=timings)["total"]
        else:
            low, high = texture2disp.predict(self.t2d, tex)
            net = resize(low, self.output_size)
            if not self.meta.get("single"):
                net = net + resize(high, self.output_size)
        return net + self.prior


def load_model(path) -> Model:
    """Load a bundle written by :func:`train_model`; InputError for a missing file, another
    kind of checkpoint or weights that do not fit the stored architecture."""
    from vhr.meso import superres, texture2disp
    from vhr.meso.texture2disp import T2DConfig, _config_from_dict, load_state, read_checkpoint

    where = "meso.load_model()"
    ck = read_checkpoint(path, MODEL_KIND, where)
    for k in ("t2d", "input_size", "output_size"):
        if k not in ck:
            raise InputError(f"{where}: 'path' must be a complete {MODEL_KIND} checkpoint, got one without {k!r}")
    t2d = texture2disp.build(_config_from_dict(T2DConfig, ck["t2d"]["config"], where))
    load_state(t2d, ck["t2d"]["state"], where)
    sr = None
    if ck.get("sr") is not None:
        sr = superres.build(_config_from_dict(superres.SRConfig, ck["sr"]["config"], where))
        load_state(sr, ck["sr"]["state"], where)
    meta = {k: v for k, v in ck.items() if k not in ("t2d", "sr", "prior_mm")}
    n_out = int(ck["output_size"])
    prior = ck.get("prior_mm")
    prior = np.zeros((n_out, n_out), np.float32) if prior is None else prior.numpy().astype(np.float32)
    if prior.shape != (n_out, n_out):
        raise InputError(f"{where}: 'path' must hold a {n_out}x{n_out} prior map, got {prior.shape}")
    meta["prior_mm"] = prior
    if sr is not None and ck["input_size"] * sr.cfg.scale != ck["output_size"]:
        raise InputError(f"{where}: 'path' must have output_size = input_size x SR scale, got {ck['output_size']}")
    return Model(t2d, sr, meta)


# ----------------------------------------------------------------------------- baselines
def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """The weighted median: argmin_s sum_i w_i |s - v_i| (w >= 0, not all 0)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    w = np.asarray(weights, dtype=np.float64).ravel()
    check(v.shape == w.shape and v.size > 0 and bool((w >= 0).all()) and w.sum() > 0, "weighted_median()",
          "values/weights", "equal-length, non-empty, weights >= 0 and not all 0", (v.shape, w.shape))
    o = np.argsort(v)
    c = np.cumsum(w[o])
    return float(v[o][np.searchsorted(c, 0.5 * c[-1])])


def fit_dark_is_deep(data: dict, sizes=(3, 5, 7, 9, 11, 15), criterion: str = "l1"):
    """Beeler's dark-is-deep on the input textures, fitted on the training set.

    For each high-pass size the scale is fitted exactly for the evaluation's own metric
    (``criterion="l1"``: the L1 over the training windows' ``eval`` texels at the output
    resolution, after the same bicubic upsampling as at test time; the L1-optimal scale is
    the weighted median of ``D / h`` with weights ``|h|``), and the size with the lowest
    training L1 is kept. ``criterion="ls"``: least squares at the input resolution (the
    previous fit). Returns a :class:`vhr.meso.darkdeep.DarkIsDeepFit` (``rms_mm``: its
    training residual: RMS for "ls", mean absolute for "l1")."""
    from vhr.meso import darkdeep, resize

    check(criterion in ("l1", "ls"), "fit_dark_is_deep()", "criterion", "'l1' or 'ls'", criterion)
    side = data["total"].shape[1]
    sc = int(round(side / data["tex_in"].shape[1]))
    best = None
    if criterion == "ls":
        d_in = area_down(data["total"].transpose(1, 2, 0), sc).transpose(2, 0, 1)
        m_in = area_down(data["eval"].astype(np.float32).transpose(1, 2, 0), sc).transpose(2, 0, 1) > 0.99
        for s in sizes:
            fit = darkdeep.fit_scale(list(data["tex_in"]), list(d_in), s, masks=list(m_in))
            if best is None or fit.rms_mm < best.rms_mm:
                best = fit
        return best
    for s in sizes:
        h = np.concatenate([resize(darkdeep.dark_is_deep(x, 1.0, s), side)[m]
                            for x, m in zip(data["tex_in"], data["eval"])]).astype(np.float64)
        d = np.concatenate([t[m] for t, m in zip(data["total"], data["eval"])]).astype(np.float64)
        ok = np.abs(h) > 1e-12
        if not ok.any():
            continue
        scale = weighted_median(d[ok] / h[ok], np.abs(h[ok]))
        l1 = float(np.mean(np.abs(scale * h - d)))
        if best is None or l1 < best.rms_mm:
            best = darkdeep.DarkIsDeepFit(scale=scale, size=int(s), rms_mm=l1)
    check(best is not None, "fit_dark_is_deep()", "data", "textures that are not constant", "constant")
    return best


def fit_darker_is_deeper(data: dict, neutral_of, highpass_size: int):
    """Seed 3.3.6 with both scales fitted by least squares on the training set.

    neutral_of: seed -> that identity's neutral input texture. Returns a DarkerIsDeeper."""
    from vhr.meso import darkdeep

    sc = int(round(data["total"].shape[1] / data["tex_in"].shape[1]))
    d_in = area_down(data["total"].transpose(1, 2, 0), sc).transpose(2, 0, 1)
    m_in = area_down(data["eval"].astype(np.float32).transpose(1, 2, 0), sc).transpose(2, 0, 1) > 0.99
    A, b = [], []
    unit = darkdeep.DarkerIsDeeper(scale_medium=1.0, scale_high=1.0, highpass_size=highpass_size)
    for tex, d, m, seed in zip(data["tex_in"], d_in, m_in, data["seed"]):
        r = darkdeep.darker_is_deeper(tex, neutral_of(seed), unit)
        A.append(np.stack([r["wrinkle_map"][m], r["high"][m]], 1))
        b.append(d[m])
    A = np.concatenate(A).astype(np.float64)
    b = np.concatenate(b).astype(np.float64)
    coef, *_ = np.linalg.lstsq(A, b, rcond=None)
    return darkdeep.DarkerIsDeeper(scale_medium=float(coef[0]), scale_high=float(coef[1]),
                                   highpass_size=highpass_size)


# ----------------------------------------------------------------------------- metrics
def metrics(pred: np.ndarray, gt: dict, i: int, atlas_res: int, texel_mm: float) -> dict:
    """Per-sample sums for the pooled metrics of one prediction (window resolution)."""
    from vhr.meso.emboss import angular_error_deg, normal_map

    ev, pig = gt["eval"][i], gt["pigment"][i]
    err = np.abs(pred - gt["total"][i])
    pm, ph = bands(pred, atlas_res)
    em = np.abs(pm - gt["medium"][i])
    eh = np.abs(ph - gt["high"][i])
    ang = angular_error_deg(normal_map(pred, texel_mm), normal_map(gt["total"][i], texel_mm))
    return {"n": int(ev.sum()), "n_pig": int(pig.sum()), "l1": float(err[ev].sum()), "l1_pig": float(err[pig].sum()),
            "l1_medium": float(em[ev].sum()), "l1_high": float(eh[ev].sum()), "ang": float(ang[ev].sum()),
            "ang_pig": float(ang[pig].sum()), "err": err, "ang_map": ang}


def _pool(rows: list[dict]) -> dict:
    n = max(1, sum(r["n"] for r in rows))
    npg = max(1, sum(r["n_pig"] for r in rows))
    return {"l1_mm": sum(r["l1"] for r in rows) / n, "l1_pigment_mm": sum(r["l1_pig"] for r in rows) / npg,
            "l1_medium_mm": sum(r["l1_medium"] for r in rows) / n, "l1_high_mm": sum(r["l1_high"] for r in rows) / n,
            "angular_deg": sum(r["ang"] for r in rows) / n, "angular_pigment_deg": sum(r["ang_pig"] for r in rows) / npg,
            "texels": sum(r["n"] for r in rows), "pigment_texels": sum(r["n_pig"] for r in rows)}


# ----------------------------------------------------------------------------- report
def _colour(err: np.ndarray, vmax: float) -> np.ndarray:
    import cv2

    x = np.clip(np.nan_to_num(err) / max(vmax, 1e-9), 0, 1)
    return cv2.applyColorMap((x * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)[..., ::-1].copy()


def _disp_img(d: np.ndarray, lo: float, hi: float) -> np.ndarray:
    x = np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1)
    return np.rint(np.repeat(x[..., None], 3, 2) * 255).astype(np.uint8)


def shade(disp: np.ndarray, texel_mm: float, albedo: float = 0.7) -> np.ndarray:
    """A texture-space render: Lambertian shading of the displacement's normal map under a
    light from the upper left (30 degrees off the normal) plus 20 % ambient, (H, W, 3)."""
    from vhr.meso.emboss import normal_map

    n = normal_map(disp, texel_mm, encoded=False)
    ldir = np.array([-0.35, 0.35, 0.87])
    ldir /= np.linalg.norm(ldir)
    s = albedo * (0.2 + 0.8 * np.clip(n @ ldir, 0, 1))
    return np.repeat(s[..., None], 3, 2).astype(np.float32)


def write_report(out: Path, test: dict, preds: dict, per: dict, summary: dict, info: dict, n_show: int = 3) -> Path:
    """error maps and renders side by side: ``out/report.html`` with PNGs under ``out/img``."""
    from vhr.io.atomic import write_text
    from vhr.io.images import write_png

    img = out / "img"
    img.mkdir(parents=True, exist_ok=True)
    show = [m for m in ("full", "no_sr", "single", "dark_is_deep", "darker_is_deeper") if m in preds]
    rows = []
    tm = test["mm_per_texel"]
    for i in range(min(n_show, len(test["name"]))):
        name = test["name"][i]
        gt = test["total"][i]
        ev = test["eval"][i]
        lo, hi = float(np.percentile(gt[ev], 1)), float(np.percentile(gt[ev], 99))
        vmax = float(np.percentile(per["dark_is_deep"][i]["err"][ev], 99)) if ev.any() else 0.1
        cells = [("texture (input)", f"{name}_tex.png"), ("ground truth", f"{name}_gt.png"),
                 ("render: ground truth", f"{name}_gt_shade.png")]
        write_png(img / f"{name}_tex.png", test["tex"][i] / max(float(np.percentile(test["tex"][i], 99)), 1e-6))
        write_png(img / f"{name}_gt.png", _disp_img(gt, lo, hi))
        write_png(img / f"{name}_gt_shade.png", shade(gt, tm))
        for m in show:
            p = preds[m][i]
            write_png(img / f"{name}_{m}.png", _disp_img(p, lo, hi))
            write_png(img / f"{name}_{m}_err.png", _colour(np.where(ev, per[m][i]["err"], 0), vmax))
            write_png(img / f"{name}_{m}_shade.png", shade(p, tm))
            cells += [(f"{m}", f"{name}_{m}.png"), (f"{m}: |error| (0..{vmax:.3f} mm)", f"{name}_{m}_err.png"),
                      (f"render: {m}", f"{name}_{m}_shade.png")]
        write_png(img / f"{name}_pigment.png", np.repeat(test["pigment"][i][..., None], 3, 2).astype(np.float32))
        cells.append(("pigment-only texels", f"{name}_pigment.png"))
        tds = "".join(f"<td><img src='img/{f}' width=192><br><small>{t}</small></td>" for t, f in cells)
        rows.append(f"<h3>{name}</h3><table><tr>{tds}</tr></table>")
    keys = ("l1_mm", "l1_pigment_mm", "l1_medium_mm", "l1_high_mm", "angular_deg", "angular_pigment_deg")
    head = "".join(f"<th>{k}</th>" for k in ("method",) + keys)
    body = "".join("<tr><td>%s</td>%s</tr>" % (m, "".join(f"<td>{summary[m][k]:.4f}</td>" for k in keys))
                   for m in summary)
    html = (f"<html><head><meta charset='utf-8'><title>vhr meso evaluate</title></head><body>"
            f"<h1>Mesoscopic detail: held-out identities</h1><pre>{json.dumps(info, indent=1)}</pre>"
            f"<table border=1 cellpadding=3><tr>{head}</tr>{body}</table>{''.join(rows)}</body></html>")
    write_text(out / "report.html", html)
    return out / "report.html"


def input_res_oracle(disp: np.ndarray, scale: int) -> np.ndarray:
    """The exact (side, side) map at the network's input grid: box-downsampled by ``scale``
    and bicubic back up, as ``no_sr`` upsamples (``scale`` 1: the map itself)."""
    from vhr.meso import resize

    return resize(area_down(disp, scale), disp.shape[0]) if scale > 1 else disp


def oracle_predictions(split_d: dict, scale: int) -> dict[str, list[np.ndarray]] | None:
    """Ground-truth references (:data:`ORACLES`) of a split's samples, (side, side) mm each.

    The components come from :func:`vhr.subject.skin.make_skin` (``parts=True``) of each
    sample's seed and expression; None when they do not reproduce the dataset's displacement
    (a dataset written by another version of the subject generator)."""
    import vhr.subject as vs
    from vhr.subject.skin import make_skin

    r0, c0, side = split_d["window"]
    win = (slice(r0, r0 + side), slice(c0, c0 + side))
    out = {k: [] for k in ORACLES}
    for i, (seed, expr) in enumerate(zip(split_d["seed"], split_d["expression"])):
        subj = vs.make(int(seed), expr, 64)
        sk, parts = make_skin(int(seed), subj.identity, subj.expression, int(split_d["atlas_res"]), parts=True)
        if not np.allclose(sk.displacement_mm[win], split_d["total"][i], atol=1e-5):
            return None
        wr = parts["forehead"] + parts["crows_feet"] + parts["nasolabial"] + parts["raised_moles"]
        out["oracle_wrinkles"].append(wr[win].astype(np.float32))
        out["oracle_input_res"].append(input_res_oracle(split_d["total"][i], scale))
    return out


# ----------------------------------------------------------------------------- evaluate
def evaluate(ds, out, st: Settings, show_progress: bool = True) -> dict:
    """Train everything on the training identities, evaluate on the held-out ones; writes
    ``out/results.json`` and ``out/report.html``; returns the summary (per method)."""
    from vhr.io.atomic import write_text
    from vhr.meso import darkdeep, resize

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
    dd = fit_dark_is_deep(train_d)

    def neutral_lookup(split_d):
        tex = {}
        for s_, e_, x_ in zip(split_d["seed"], split_d["expression"], split_d["tex_in"]):
            if e_ == "neutral":
                tex[s_] = x_
        return tex

    neutral_train, neutral_test = neutral_lookup(train_d), neutral_lookup(test_d)
    has_dd2 = bool(neutral_train) and bool(neutral_test)
    dd2 = fit_darker_is_deeper(train_d, neutral_train.__getitem__, dd.size) if has_dd2 else None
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
    summary = {m: _pool(rows) for m, rows in per.items()}
    # per-band reference: how big is each band at all (the L1 of predicting zero for it)
    info = {"dataset": str(ds.root), "atlas_res": ares, "window": list(train_d["window"]), "input_size":
            full.input_size, "output_size": full.output_size, "scale": st.scale, "mm_per_texel": tm,
            "train_samples": len(train_d["name"]), "test_samples": len(test_d["name"]),
            "train_seeds": sorted(set(train_d["seed"])), "test_seeds": sorted(set(test_d["seed"])),
            "dark_is_deep": {"scale": dd.scale, "size": dd.size, "train_rms_mm": dd.rms_mm},
            "darker_is_deeper": asdict(dd2) if dd2 is not None else None, "settings": asdict(st),
            "timing_s": {**timing, "total_s": time.perf_counter() - t0}}
    write_report(out, test_d, preds, per, summary, info)
    write_text(out / "results.json", json.dumps({"summary": summary, "info": info}, indent=1))
    return {"summary": summary, "info": info}


def final_line(summary: dict) -> str:
    """The CLI's last line."""
    f, d = summary["full"], summary["dark_is_deep"]
    return (f"l1_mm={f['l1_mm']:.4f} l1_darkdeep_mm={d['l1_mm']:.4f} l1_pigment_mm={f['l1_pigment_mm']:.4f} "
            f"l1_pigment_darkdeep_mm={d['l1_pigment_mm']:.4f}")
