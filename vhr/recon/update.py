"""The optical-flow based vertex update (seed 3.4.2, eq 3.1/3.2).

Stereo cues: vertex i projects to ``p_k = P_k(x-hat_i)`` in view k of X; the complete flow
``F_k^l`` (:mod:`vhr.recon.correspond`) carries it to ``p_l``. Reference cues: the template
vertex y_i projects to ``q_j = Q_j(y_i)`` in view j of the template Y; ``G_j^k`` carries it
to ``p_k``, then ``F_k^l`` to ``p_l``. All cues of a vertex enter one closed-form
triangulation (eq 3.2, :func:`vhr.recon.triangulation.triangulate_cues`), stereo weighted
``gamma s^2`` and reference ``(1 - gamma) r s``, gamma scheduled 0 -> 1 over the iterations.

Confidences (:mod:`vhr.recon.confidence`): the flow's matching term (local ZNCC), the round
trip ``exp(-kappa d^2)`` with kappa = 20 (d in pixels of the capture), the epipolar factor
``exp(-lambda dl^2)`` with lambda = 500 per cm^2 (stereo only), z-buffer visibility and the
``(n . d)^2`` factor in every view involved. Pairs of views whose relative head rotation
exceeds 20 degrees are not flowed; because vhr's ``mvs-12`` rig spaces its cameras 30
degrees apart (the seed does not give its layout), :class:`UpdateConfig` also keeps each
view's ``min_partners`` nearest views (documented deviation; 0 restores the seed's rule).
A Tukey biweight with a 1 cm cut (the seed's outlier constant) damps cues that move a vertex
implausibly far in one step.

Cost (``benchmarks/recon_frame.py``): the fields dominate a frame. :func:`compute_flows`
shares each view's surface points among the pairs that use them, and by default computes
each field in a window around the face (``flow_window_px``, 48 px at 512) with 3 DIS
variational-refinement iterations instead of the MEDIUM preset's 5
(``dis_refine_iterations``): DIS's results move by a few tenths of a pixel with any change of
its input's extent (as much as with a one-pixel shift of both images), and on the
development frames (seeds 8 and 9, not evaluated) both settings kept or lowered the surface
and correspondence errors. ``flow_window_px=None, dis_refine_iterations=None`` restores the
whole-image fields of the MEDIUM preset. ``flow_threads`` computes the fields of one call
in parallel (the same fields), which helps a lone frame, not frames already run in parallel.
The head rotations between views come from one rigid fit per mesh pair composed with the
cameras' rotations (:func:`head_rotation_matrix`), and the stereo pairs are chosen from them
at 1e-6 degrees, so that a symmetric rig's equal angles pick the same pairs on every machine
(:func:`select_stereo_pairs`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from vhr.errors import check
from vhr.mesh import face_normals, vertex_normals
from vhr.recon import SEED_LENGTH_UNIT_M
from vhr.recon.confidence import (
    KAPPA,
    LAMBDA,
    MAX_PAIR_ROTATION_DEG,
    epipolar_confidence,
    epipolar_distance,
    facing_factor,
    round_trip_confidence,
    sample_field,
    visibility_from_depth,
)
from vhr.recon.correspond import (
    CorrespondenceField,
    Raster,
    coordinate_image,
    correspondence_field,
    field_window,
    rasterize,
    surface_points,
)
from vhr.recon.pca import procrustes
from vhr.recon.triangulation import CuePair, triangulate_cues
from vhr.stage.camera import Camera


@dataclass(frozen=True)
class UpdateConfig:
    """Settings of the flow-based update (seed 3.4.2).

    kappa: round-trip strictness (20, per pixel^2 of the capture); lam: epipolar strictness
    (500 per cm^2); max_pair_rotation_deg: the 20 degree skip; min_partners: nearest views
    kept per view whatever their angle (see module docstring); reference_views: template views
    flowed to each target view (the nearest by head rotation); blur_sigma_px: Gaussian blur of
    the warp field at 512 px (scaled with the image width); flow_method: "dis" or "deepflow";
    dis_finest_scale: DIS's finest pyramid level (0: full resolution; 1: the MEDIUM preset's
    half resolution, :func:`vhr.recon.warp.compute_flow`); dis_refine_iterations: DIS's
    variational refinement iterations per level (3, module docstring; None: the MEDIUM
    preset's 5);
    flow_window_px: compute each field (hole fill, warp, flow, matching, round trip) only in
    the bounding box of its first view's rasterised head grown by this margin at 512 px
    (scaled with the width), which holds every pixel a cue reads (None: the whole image,
    :func:`vhr.recon.correspond.correspondence_field`);
    tukey_m: the Tukey cut of the per-step displacement (1 cm); vis_tol_m: z-buffer tolerance;
    image_gamma: exponent applied to the linear images before flow (1 / 2.2);
    flow_threads: threads computing the fields of one :func:`compute_flows` call (1; the
    fields do not depend on it: each is computed alone, as with one thread).
    """

    kappa: float = KAPPA
    lam: float = LAMBDA
    max_pair_rotation_deg: float = MAX_PAIR_ROTATION_DEG
    min_partners: int = 2
    reference_views: int = 1
    blur_sigma_px: float = 2.0
    flow_method: str = "dis"
    dis_finest_scale: int = 0
    dis_refine_iterations: int | None = 3
    flow_window_px: int | None = 48
    tukey_m: float = 0.01
    vis_tol_m: float = 2e-3
    image_gamma: float = 1.0 / 2.2
    unit_m: float = SEED_LENGTH_UNIT_M
    flow_threads: int = 1

    def __post_init__(self) -> None:
        w = "UpdateConfig()"
        check(self.kappa >= 0 and self.lam >= 0, w, "kappa/lam", ">= 0", (self.kappa, self.lam))
        check(self.min_partners >= 0, w, "min_partners", ">= 0", self.min_partners)
        check(self.reference_views >= 1, w, "reference_views", ">= 1", self.reference_views)
        check(self.flow_method in ("dis", "deepflow"), w, "flow_method", "'dis' or 'deepflow'", self.flow_method)
        check(self.tukey_m > 0, w, "tukey_m", "> 0", self.tukey_m)
        check(int(self.dis_finest_scale) >= 0, w, "dis_finest_scale", ">= 0", self.dis_finest_scale)
        check(int(self.flow_threads) >= 1, w, "flow_threads", ">= 1", self.flow_threads)
        check(self.dis_refine_iterations is None or int(self.dis_refine_iterations) >= 0, w,
              "dis_refine_iterations", "None or >= 0", self.dis_refine_iterations)
        check(self.flow_window_px is None or int(self.flow_window_px) >= 0, w, "flow_window_px", "None or >= 0",
              self.flow_window_px)


@dataclass(frozen=True, eq=False)
class ViewState:
    """One view of a mesh estimate: raster (z-buffer), visible (V,) bool, facing (V,) (n.d)^2."""

    raster: Raster
    visible: np.ndarray
    facing: np.ndarray


def view_states(cameras: Sequence[Camera], vertices: np.ndarray, faces: np.ndarray, normal_faces: np.ndarray,
                *, vis_tol_m: float = 2e-3) -> list[ViewState]:
    """Rasterise a mesh (all ``faces``) into every camera; visibility and (n.d)^2 per vertex.

    normal_faces: the faces whose area-weighted normals define n_i (the skin; eyes get
    their own faces' normals through the same call since they are part of ``faces``).
    """
    X = np.asarray(vertices, np.float64)
    n = vertex_normals(X, normal_faces)
    out = []
    for cam in cameras:
        r = rasterize(cam, X, faces)
        vis = visibility_from_depth(cam, X, r.depth, tol_m=vis_tol_m)
        out.append(ViewState(r, vis, facing_factor(cam, X, n, vis)))
    return out


def head_rotation_matrix(cams_a: Sequence[Camera], X_a: np.ndarray, cams_b: Sequence[Camera],
                         X_b: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(A, B) relative head rotation (degrees) between mesh X_a in each camera of a and X_b in each of b.

    The angle of :func:`vhr.recon.confidence.relative_head_rotation_deg` of
    ``cam_a.world_to_camera(X_a[ids])`` and ``cam_b.world_to_camera(X_b[ids])``. The closest
    rigid transform commutes with rigid motions of its two point sets, so it is fitted once in
    world coordinates (rotation P) and is ``R_b P R_a^T`` between the two cameras' frames: one
    fit instead of A x B (the same angles to rounding)."""
    P = procrustes(np.asarray(X_a, np.float64)[ids], np.asarray(X_b, np.float64)[ids]).R
    Ra = np.stack([np.asarray(c.R, np.float64) for c in cams_a])
    Rb = np.stack([np.asarray(c.R, np.float64) for c in cams_b])
    M = np.einsum("bij,jk,alk->abil", Rb, P, Ra)                  # (A, B, 3, 3): R_b P R_a^T
    return np.degrees(Rotation.from_matrix(M.reshape(-1, 3, 3)).magnitude()).reshape(len(cams_a), len(cams_b))


def select_stereo_pairs(angles: np.ndarray, max_deg: float, min_partners: int) -> list[tuple[int, int]]:
    """Ordered pairs (k, l), both directions, from a symmetric (C, C) rotation matrix (degrees).

    Each view k keeps every view within ``max_deg`` and its ``min_partners`` nearest. The
    angles are compared at 1e-6 degrees: a symmetric rig gives equal angles that rounding
    alone would otherwise order (mvs-12's view 6 is 33.464 degrees from views 0 and 1, and
    views 7-10 are exactly 20 degrees apart), so that the pairs, and so the meshes, would
    depend on the machine's floating-point rounding. Among equal angles a view prefers a
    pair already kept (a tie adds no field), then the lower view index."""
    a = np.round(np.asarray(angles, np.float64), 6)
    C = len(a)
    keep = set()
    for k in range(C):
        order = sorted((int(x) for x in range(C) if x != k),
                       key=lambda x: (a[k, x], (min(k, x), max(k, x)) not in keep, x))
        for rank, l in enumerate(order):  # noqa: E741
            if a[k, l] <= max_deg or rank < min_partners:
                keep.add((min(k, l), max(k, l)))
    pairs = []
    for a_, b in sorted(keep):
        pairs += [(a_, b), (b, a_)]
    return pairs


@dataclass(frozen=True, eq=False)
class FlowSet:
    """All complete flow fields of one flow computation.

    stereo: {(k, l): field k -> l}; reference: {(j, k): template view j -> target view k};
    reference_back: {(j, k): target view k -> template view j}; round_trip: {key: (H, W)
    round-trip confidence map of the forward field}, keys ("s", k, l), ("r", j, k);
    angles: (C, C) stereo head rotations (deg).
    """

    stereo: dict
    reference: dict
    reference_back: dict
    round_trip: dict
    angles: np.ndarray = field(repr=False)

    def partners(self, k: int) -> list[int]:
        return sorted(l for (a, l) in self.stereo if a == k)  # noqa: E741


def prepare_images(images: Sequence[np.ndarray], gamma: float) -> list[np.ndarray]:
    """Gamma-encode linear images for flow (contrast in the dark skin), normalised by the 99.5th percentile."""
    out = []
    for img in images:
        a = np.maximum(np.asarray(img, np.float32), 0.0)
        hi = max(float(np.percentile(a, 99.5)), 1e-8)
        out.append(np.clip(a / hi, 0, 1) ** np.float32(gamma))
    return out


def compute_flows(images: Sequence[np.ndarray], cameras: Sequence[Camera], X: np.ndarray,
                  t_images: Sequence[np.ndarray], t_cameras: Sequence[Camera], Y: np.ndarray, faces: np.ndarray,
                  skin_ids: np.ndarray, states: Sequence[ViewState], t_states: Sequence[ViewState],
                  config: UpdateConfig, *, reference: bool = True, show_progress: bool = True) -> FlowSet:
    """Stereo fields between selected target views and reference fields template -> target (3.4.1).

    images / t_images: pre-processed (H, W) target and template images (:func:`prepare_images`);
    X: current estimate, Y: the template mesh (same topology); states / t_states: their
    :func:`view_states`; reference: False skips the template fields (for gamma = 1, where
    eq 3.2 does not use them).
    """
    from vhr.progress import progress

    F = np.asarray(faces)
    width = cameras[0].sensor_size[0]          # the full sensor's: a face crop keeps its sampling
    blur = config.blur_sigma_px * width / 512.0
    margin = int(np.ceil((config.flow_window_px or 0) * width / 512.0))
    ang = head_rotation_matrix(cameras, X, cameras, X, skin_ids)
    pairs = select_stereo_pairs(ang, config.max_pair_rotation_deg, config.min_partners)
    rang = head_rotation_matrix(t_cameras, Y, cameras, X, skin_ids)
    refs = []
    for k in range(len(cameras)):
        js = [int(j) for j in np.argsort(rang[:, k])]
        keep = [j for j in js if rang[j, k] <= config.max_pair_rotation_deg][:config.reference_views]
        refs += [(j, k) for j in (keep or js[:1])]
    if not reference:
        refs = []
    stereo, ref, back, rt = {}, {}, {}, {}
    jobs = [("s", a, b) for a, b in pairs] + [("r", j, k) for j, k in refs] + [("b", j, k) for j, k in refs]
    # what a field needs of its views: (camera, raster, mesh, image) of view k, the same of view
    # l, and the key of mesh l's surface points at view k's pixels ("x"/"t": a target/template
    # raster; "X"/"Y": the estimate/the template), which every pair sharing them reuses
    tgt = [(cameras[i], states[i].raster, X, images[i]) for i in range(len(cameras))]
    tpl = [(t_cameras[j], t_states[j].raster, Y, t_images[j]) for j in range(len(t_cameras))]
    spec = {}
    for kind, a, b in jobs:
        if kind == "s":
            spec[(kind, a, b)] = (tgt[a], tgt[b], ("x", a, "X"))
        elif kind == "r":   # template view a -> target view b
            spec[(kind, a, b)] = (tpl[a], tgt[b], ("t", a, "X"))
        else:               # target view b -> template view a
            spec[(kind, a, b)] = (tgt[b], tpl[a], ("x", b, "Y"))
    meshes = {"X": X, "Y": Y}
    normals = {key: face_normals(np.asarray(v, np.float64), F) for key, v in meshes.items()}
    points = {}
    for view_k, _, key in spec.values():
        if key not in points:
            points[key] = surface_points(view_k[1], meshes[key[2]], F)

    flow_options = {} if config.dis_refine_iterations is None else {"refine_iterations": config.dis_refine_iterations}

    def run(job):
        (cam_k, ras_k, _, img_k), (cam_l, ras_l, verts_l, img_l), key = spec[job]
        c, v = coordinate_image(cam_k, ras_k, None, cam_l, ras_l, verts_l, F, tol_m=config.vis_tol_m,
                                points_l=points[key], normals_l=normals[key[2]])
        win = None if config.flow_window_px is None else field_window(ras_k.mask, margin)
        return correspondence_field(img_k, img_l, c, v, blur_sigma_px=blur, flow_method=config.flow_method,
                                    finest_scale=config.dis_finest_scale, window=win, flow_options=flow_options)

    n_threads = min(int(config.flow_threads), len(jobs))
    if n_threads > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(n_threads) as pool:
            fields = list(progress(pool.map(run, jobs), total=len(jobs), desc="flows", disable=not show_progress))
    else:
        fields = [run(job) for job in progress(jobs, desc="flows", disable=not show_progress)]
    for (kind, a, b), f in zip(jobs, fields):
        {"s": stereo, "r": ref, "b": back}[kind][(a, b)] = f
    for (k, l), f in stereo.items():  # noqa: E741
        rt[("s", k, l)] = round_trip_confidence(f.flow, stereo[(l, k)].flow, config.kappa, window=f.window)
    for (j, k), f in ref.items():
        rt[("r", j, k)] = round_trip_confidence(f.flow, back[(j, k)].flow, config.kappa, window=f.window)
    return FlowSet(stereo, ref, back, rt, ang)


def _stereo_s(fs: FlowSet, cams: Sequence[Camera], k: int, l: int, p_k: np.ndarray,  # noqa: E741
              fac_k: np.ndarray, fac_l: np.ndarray, cfg: UpdateConfig) -> tuple[np.ndarray, np.ndarray]:
    f = fs.stereo[(k, l)]
    p_l = sample_field(f.field, p_k).astype(np.float64)
    s = sample_field(fs.round_trip[("s", k, l)], p_k).astype(np.float64)
    s *= sample_field(f.matching, p_k)
    s *= epipolar_confidence(epipolar_distance(cams[k], cams[l], p_k, p_l), cfg.lam, unit_m=cfg.unit_m)
    s *= fac_k * fac_l
    H, W = f.field.shape[:2]
    inside = (p_k[:, 0] >= 0) & (p_k[:, 0] <= W - 1) & (p_k[:, 1] >= 0) & (p_k[:, 1] <= H - 1)
    return p_l, np.where(inside & np.isfinite(s), s, 0.0)


@dataclass(frozen=True, eq=False)
class UpdateResult:
    """Result of :func:`flow_update`.

    targets: (V, 3) triangulated x-hat_i (NaN where no cue); confidence: (V,) the eq 3.3
    bracket (summed cue weight) times the Tukey weight; n_stereo, n_reference: cue pairs used.
    """

    targets: np.ndarray
    confidence: np.ndarray
    n_stereo: int
    n_reference: int


def flow_update(fs: FlowSet, cameras: Sequence[Camera], X: np.ndarray, states: Sequence[ViewState],
                t_cameras: Sequence[Camera], Y: np.ndarray, t_states: Sequence[ViewState], gamma: float,
                config: UpdateConfig, active: np.ndarray | None = None) -> UpdateResult:
    """Eq 3.2 for every vertex of the estimate X (V, 3) with the flows ``fs`` and weight ``gamma``.

    active: (V,) bool of the vertices to update (default all).
    """
    X = np.asarray(X, np.float64)
    V = len(X)
    act = np.ones(V, bool) if active is None else np.asarray(active, bool)
    proj = [c.project(X) for c in cameras]
    stereo, reference = [], []
    if gamma > 0:
        for (k, l) in fs.stereo:  # noqa: E741
            p_l, s = _stereo_s(fs, cameras, k, l, proj[k], states[k].facing, states[l].facing, config)
            s = np.where(act, s, 0.0)
            if s.any():
                stereo.append(CuePair(k, l, proj[k], p_l, s))
    if gamma < 1:
        for (j, k), g in fs.reference.items():
            q = t_cameras[j].project(Y)
            p_k = sample_field(g.field, q).astype(np.float64)
            r = sample_field(fs.round_trip[("r", j, k)], q).astype(np.float64) * sample_field(g.matching, q)
            r *= t_states[j].facing * states[k].facing
            Ht, Wt = g.field.shape[:2]
            r = np.where((q[:, 0] >= 0) & (q[:, 0] <= Wt - 1) & (q[:, 1] >= 0) & (q[:, 1] <= Ht - 1) & act, r, 0.0)
            # s_k^l at p_k: the visibility factors are the vertex's in views k and l of X
            for l in fs.partners(k):  # noqa: E741
                p_l, s = _stereo_s(fs, cameras, k, l, p_k, states[k].facing, states[l].facing, config)
                w = r * s
                if w.any():
                    reference.append(CuePair(k, l, p_k, p_l, w))
    if not stereo and not reference:
        return UpdateResult(np.full((V, 3), np.nan), np.zeros(V), 0, 0)
    res = triangulate_cues(cameras, stereo, reference, float(gamma))
    T = np.where(res.valid[:, None], res.points, np.nan)
    d = np.linalg.norm(T - X, axis=1)
    tuk = np.where(np.isfinite(d) & (d < config.tukey_m), (1.0 - (d / config.tukey_m) ** 2) ** 2, 0.0)
    conf = np.where(res.valid, res.weight, 0.0) * tuk
    return UpdateResult(T, conf, len(stereo), len(reference))


def median_eye_region(images: Sequence[np.ndarray], states: Sequence[ViewState], eye_faces: np.ndarray) -> list:
    """Seed 3.4.5: 3 x 3 median filter inside the rasterised eye region of each view."""
    from vhr.recon.eyes import median3x3_in_mask

    out = []
    ef = np.zeros(int(max(s.raster.front.shape[0] for s in states)), bool)
    ef[np.asarray(eye_faces, np.int64)] = True
    for img, st in zip(images, states):
        m = st.raster.mask & ef[np.maximum(st.raster.face, 0)]
        m = cv2.dilate(m.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        out.append(median3x3_in_mask(img, m) if m.any() else img)
    return out


__all__ = ["CorrespondenceField", "FlowSet", "UpdateConfig", "UpdateResult", "ViewState", "compute_flows",
           "flow_update", "median_eye_region", "prepare_images", "select_stereo_pairs", "view_states"]
