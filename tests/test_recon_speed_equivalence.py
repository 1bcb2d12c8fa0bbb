"""The reconstruction's flow speedups give bitwise the results of the straightforward code.

Each optimised function is compared, with ``np.array_equal``, against a reference written
the plain way (the code the speedups replaced): the z-buffer rasteriser (row spans instead
of power-of-two boxes, scatter-min instead of a sort) against the box sweep of
:func:`vhr.mesh.covered_pixels`; interpolation on covered pixels only against ``einsum``
over the whole image; coordinate images from shared surface points against their own;
the biharmonic hole fill assembled near the holes only against the whole image's stencils;
and :func:`vhr.recon.update.compute_flows` (shared surface points, optional threads)
against a loop of :func:`coordinate_image` and :func:`correspondence_field` per pair.
Tiny synthetic images, no rendering.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from vhr.mesh import covered_pixels, face_normals
from vhr.recon import warp
from vhr.recon.correspond import (
    Raster,
    coordinate_image,
    correspondence_field,
    rasterize,
    surface_points,
)

# --- references: the plain versions -------------------------------------------------------

def rasterize_reference(camera, vertices, faces, near=1e-3):
    """Box sweep over every candidate pixel, nearest by a stable sort (ties: first swept)."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    H, Wd = camera.height, camera.width
    Xc = camera.world_to_camera(V)
    z = Xc[:, 2]
    K = camera.K
    zs = np.where(z > near, z, np.nan)
    px = np.stack([K[0, 0] * Xc[:, 0] / zs + K[0, 1] * Xc[:, 1] / zs + K[0, 2], K[1, 1] * Xc[:, 1] / zs + K[1, 2]], 1)
    n = face_normals(V, F)
    front = (n * (V[F].mean(1) - camera.center)).sum(1) < 0
    face = np.full(H * Wd, -1, np.int64)
    depth = np.full(H * Wd, np.inf)
    bary = np.zeros((H * Wd, 3))
    p = px[F]
    ids = np.flatnonzero(np.isfinite(p).all((1, 2)))
    lo = np.floor(p[ids].min(1)).astype(np.int64)
    hi = np.ceil(p[ids].max(1)).astype(np.int64)
    inside = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < Wd) & (lo[:, 1] < H)
    ids, lo, hi = ids[inside], np.maximum(lo[inside], 0), np.minimum(hi[inside], [Wd - 1, H - 1])
    pix_l, z_l, f_l, b_l = [], [], [], []
    for fid, X, Y, l0, l1, l2, m in covered_pixels(p, ids, lo, hi, Wd, H, eps=-1e-9, budget=2_000_000,
                                                   skip_degenerate=True):
        r, c = np.nonzero(m)
        w = np.stack([l0[r, c], l1[r, c], l2[r, c]], 1) / z[F[fid]][r]
        s = w.sum(1)
        b_l.append(w / s[:, None])
        z_l.append(1.0 / s)
        pix_l.append(Y[r, c] * Wd + X[r, c])
        f_l.append(fid[r])
    if pix_l:
        pix, zz = np.concatenate(pix_l), np.concatenate(z_l)
        order = np.lexsort((zz, pix))
        ps = pix[order]
        win = order[np.r_[True, ps[1:] != ps[:-1]]]
        face[pix[win]] = np.concatenate(f_l)[win]
        depth[pix[win]] = zz[win]
        bary[pix[win]] = np.concatenate(b_l)[win]
    return Raster(face.reshape(H, Wd), bary.reshape(H, Wd, 3), depth.reshape(H, Wd), front)


def interpolate_reference(raster, values, faces):
    f = np.where(raster.face >= 0, raster.face, 0)
    out = np.einsum("hwk,hwkc->hwc", raster.bary, np.asarray(values, np.float64)[np.asarray(faces)[f]])
    return np.where(raster.mask[..., None], out, 0.0)


def coordinate_image_reference(cam_k, raster_k, cam_l, raster_l, verts_l, faces, tol_m=2e-3):
    F = np.asarray(faces, np.int64)
    flat = interpolate_reference(raster_k, verts_l, F).reshape(-1, 3)
    m = raster_k.mask.ravel()
    coords = np.zeros((flat.shape[0], 2))
    valid = np.zeros(flat.shape[0], bool)
    pts = flat[m]
    uv = cam_l.project(pts)
    zl = cam_l.depth(pts)
    u, v = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    ins = (zl > 0) & (u >= 0) & (u < cam_l.width) & (v >= 0) & (v < cam_l.height) & np.isfinite(uv).all(1)
    unocc = zl <= raster_l.depth[np.clip(v, 0, cam_l.height - 1), np.clip(u, 0, cam_l.width - 1)] + tol_m
    nl = face_normals(verts_l, F)[raster_k.face.ravel()[m]]
    coords[m] = uv
    valid[m] = ins & unocc & ((nl * (pts - cam_l.center)).sum(1) < 0)
    H, Wd = raster_k.face.shape
    return coords.reshape(H, Wd, 2).astype(np.float32), valid.reshape(H, Wd)


def biharmonic_reference(F, valid, unknown, eps=1e-8):
    """The thin-plate fill with every stencil of the image enumerated (the same solver)."""
    H, W, C = F.shape
    dom = (valid | unknown).ravel()
    n = int(unknown.sum())
    idx = -np.ones(H * W, np.int64)
    idx[np.flatnonzero(unknown)] = np.arange(n)
    u0 = warp._push_pull(F, valid.astype(np.float64))
    yy, xx = np.mgrid[0:H, 0:W]
    yy, xx = yy.ravel(), xx.ravel()
    p = yy * W + xx
    r2 = np.sqrt(2.0)
    stencils = [(np.stack([p - 1, p, p + 1], 1)[(xx > 0) & (xx < W - 1)], np.array([1.0, -2.0, 1.0])),
                (np.stack([p - W, p, p + W], 1)[(yy > 0) & (yy < H - 1)], np.array([1.0, -2.0, 1.0])),
                (np.stack([p, p + 1, p + W, p + W + 1], 1)[(xx < W - 1) & (yy < H - 1)],
                 np.array([r2, -r2, -r2, r2]))]
    rows, cols, vals, krow, kval, kpix = [], [], [], [], [], []
    m = 0
    for pts, coef in stencils:
        pts = pts[dom[pts].all(1) & (idx[pts] >= 0).any(1)]
        k = len(pts)
        r = np.repeat(np.arange(m, m + k), pts.shape[1])
        cv = np.tile(coef, k)
        cc = idx[pts.ravel()]
        isu = cc >= 0
        rows.append(r[isu])
        cols.append(cc[isu])
        vals.append(cv[isu])
        krow.append(r[~isu])
        kval.append(cv[~isu])
        kpix.append(pts.ravel()[~isu])
        m += k
    A = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(m, n)).tocsr()
    Ff = F.reshape(-1, C)
    kr, kv, kp = np.concatenate(krow), np.concatenate(kval), np.concatenate(kpix)
    b = -np.stack([np.bincount(kr, kv * Ff[kp, c], m) for c in range(C)], 1)
    M = (A.T @ A + eps * sp.identity(n)).tocsc()
    lu = spla.splu(M, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    sol = lu.solve(A.T @ b + eps * u0[unknown])
    out = F.copy()
    out[unknown] = sol
    return out


# --- fixtures -----------------------------------------------------------------------------

def same_raster(a, b):
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("face", "bary", "depth", "front"))


@pytest.fixture(scope="module")
def head():
    """The template head seen by a few mvs-12 cameras at 64 px, and a perturbed estimate."""
    from vhr.stage.presets import load_rig
    from vhr.subject.template import load_template

    tpl = load_template()
    Y = np.asarray(tpl.vertices, np.float64)
    rng = np.random.default_rng(0)
    X = Y + rng.normal(0, 3e-4, Y.shape) + np.array([1e-3, -5e-4, 2e-3])
    cams = [load_rig("mvs-12", width=64)[i] for i in (2, 3, 4, 8)]
    return tpl, Y, X, cams


# --- tests --------------------------------------------------------------------------------

def test_rasterize_matches_box_sweep_on_random_triangles():
    """Random soup with slivers, degenerate, huge, off-image and vertex-sharing triangles."""
    from vhr.stage.camera import Camera

    rng = np.random.default_rng(1)
    cam = Camera.look_at("c", [0, 0, 1.0], [0, 0, 0], width=40, height=33, fov_deg=50)
    for trial in range(6):
        V = np.c_[rng.uniform(-0.6, 0.6, (90, 2)), rng.uniform(-0.3, 0.3, 90)]
        V[:10, 2] = 0.0
        F = rng.integers(0, 90, (140, 3))
        F[:20] = rng.integers(0, 10, (20, 3))         # a shared plane: equal depths on shared edges
        F[20] = [1, 1, 2]                             # degenerate
        V[30] = V[31] + [1e-7, 3e-8, 0]               # sliver
        F[21] = [30, 31, 32]
        V[40] = [0, 0, 0.999]                         # near the camera: huge, off image
        F[22] = [40, 41, 42]
        V[50] = [0, 0, 1.5]                           # behind the camera
        F[23] = [50, 51, 52]
        r, ref = rasterize(cam, V, F), rasterize_reference(cam, V, F)
        assert same_raster(r, ref), trial
        assert r.mask.any()


def test_rasterize_matches_box_sweep_on_the_head(head):
    tpl, Y, X, cams = head
    for cam in cams:
        for M in (Y, X):
            assert same_raster(rasterize(cam, M, tpl.faces), rasterize_reference(cam, M, tpl.faces))


def test_interpolation_and_coordinate_images(head):
    tpl, Y, X, cams = head
    F = tpl.faces
    rX = [rasterize(c, X, F) for c in cams]
    rY = [rasterize(c, Y, F) for c in cams]
    for k in range(len(cams)):
        assert np.array_equal(rX[k].interpolate(Y, F), interpolate_reference(rX[k], Y, F))
        assert np.array_equal(surface_points(rX[k], Y, F), interpolate_reference(rX[k], Y, F)[rX[k].mask])
    for k, l, rk, rl, Vl in ((0, 1, rX, rX, X), (1, 0, rX, rX, X), (2, 2, rY, rX, X), (3, 2, rX, rY, Y)):  # noqa: E741
        ref = coordinate_image_reference(cams[k], rk[k], cams[l], rl[l], Vl, F)
        plain = coordinate_image(cams[k], rk[k], None, cams[l], rl[l], Vl, F)
        shared = coordinate_image(cams[k], rk[k], None, cams[l], rl[l], Vl, F,
                                  points_l=surface_points(rk[k], Vl, F), normals_l=face_normals(Vl, F))
        for got in (plain, shared):
            assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
        assert ref[1].any()


def test_projection_in_chunks_is_the_projection(head):
    from vhr.recon.correspond import _in_chunks

    _, Y, X, cams = head
    pts = np.concatenate([X, Y])
    for fn in (cams[0].world_to_camera, cams[1].project, cams[2].depth):
        assert np.array_equal(_in_chunks(fn, pts, rows=997), fn(pts))


def test_push_pull_selection_for_masks():
    rng = np.random.default_rng(5)
    F = rng.normal(0, 50, (31, 26, 2))
    w = (rng.random((31, 26)) > 0.7).astype(np.float64)
    F[w == 0] = 0.0
    assert np.array_equal(warp._push_pull(F, w, binary=True), warp._push_pull(F, w))


def test_biharmonic_fill_matches_whole_image_assembly(monkeypatch):
    rng = np.random.default_rng(2)
    H, W = 37, 45
    yy, xx = np.mgrid[0:H, 0:W]
    field = np.stack([xx * 1.03 + 0.02 * yy + 3, yy * 0.97 - 0.01 * xx ** 1.5], 2).astype(np.float32)
    valid = ((xx - 22) ** 2 / 300 + (yy - 18) ** 2 / 150) < 1
    valid &= rng.random((H, W)) > 0.05                # interior holes
    valid[5:9, 30:34] = True                          # an island
    got = [warp.smooth_warp_field(field, valid, blur_sigma_px=1.0),
           warp.fill_holes(field, valid, "biharmonic"), warp.fill_holes(field, valid, "auto", band_px=3)]
    monkeypatch.setattr(warp, "_biharmonic_fill", biharmonic_reference)
    ref = [warp.smooth_warp_field(field, valid, blur_sigma_px=1.0),
           warp.fill_holes(field, valid, "biharmonic"), warp.fill_holes(field, valid, "auto", band_px=3)]
    for g, r in zip(got, ref):
        assert np.array_equal(g, r)


@pytest.mark.parametrize("window_px", [None, 48])
def test_compute_flows_matches_the_plain_loop(head, window_px):
    from vhr.recon.confidence import round_trip_confidence
    from vhr.recon.correspond import field_window
    from vhr.recon.update import UpdateConfig, compute_flows, view_states
    from vhr.subject.template import PARTS

    tpl, Y, X, cams = head
    F = tpl.faces
    skin_faces = F[tpl.face_part <= PARTS.index("mouth")]
    skin_ids = np.flatnonzero(tpl.vertex_part == PARTS.index("skin"))
    rng = np.random.default_rng(3)

    def img():
        return cv2.GaussianBlur(rng.random((64, 64)).astype(np.float32), (0, 0), 1.2)

    images = [img() for _ in cams]
    t_images = [img() for _ in cams]
    states = view_states(cams, X, F, skin_faces)
    t_states = view_states(cams, Y, F, skin_faces)
    cfg = UpdateConfig(flow_window_px=window_px)
    fs = compute_flows(images, cams, X, t_images, cams, Y, F, skin_ids, states, t_states, cfg, show_progress=False)
    fs2 = compute_flows(images, cams, X, t_images, cams, Y, F, skin_ids, states, t_states,
                        dataclasses.replace(cfg, flow_threads=2), show_progress=False)
    blur = cfg.blur_sigma_px * cams[0].sensor_size[0] / 512.0
    assert fs.stereo and fs.reference

    def ref_field(ck, rk, ik, cl, rl, il, Vl):
        c, v = coordinate_image_reference(ck, rk, cl, rl, Vl, F)
        win = None if window_px is None else field_window(rk.mask, int(np.ceil(window_px * 64 / 512)))
        return correspondence_field(ik, il, c, v, blur_sigma_px=blur, finest_scale=cfg.dis_finest_scale, window=win,
                                    flow_options=dict(refine_iterations=cfg.dis_refine_iterations))

    ref = {}
    for (a, b) in fs.stereo:
        ref[("s", a, b)] = ref_field(cams[a], states[a].raster, images[a], cams[b], states[b].raster, images[b], X)
    for (j, k) in fs.reference:
        ref[("r", j, k)] = ref_field(cams[j], t_states[j].raster, t_images[j], cams[k], states[k].raster,
                                     images[k], X)
        ref[("b", j, k)] = ref_field(cams[k], states[k].raster, images[k], cams[j], t_states[j].raster,
                                     t_images[j], Y)
    for got in (fs, fs2):
        for kind, d in (("s", got.stereo), ("r", got.reference), ("b", got.reference_back)):
            for key, f in d.items():
                r = ref[(kind,) + key]
                assert all(np.array_equal(getattr(f, n), getattr(r, n)) for n in ("field", "flow", "matching"))
        for (k, l) in got.stereo:  # noqa: E741
            f = ref[("s", k, l)]
            assert np.array_equal(got.round_trip[("s", k, l)],
                                  round_trip_confidence(f.flow, ref[("s", l, k)].flow, cfg.kappa, window=f.window))
            whole = round_trip_confidence(f.flow, ref[("s", l, k)].flow, cfg.kappa)
            if f.window is not None:        # the window's values are the whole image's, 0 outside
                y0, y1, x0, x1 = f.window
                inside = np.zeros(whole.shape, bool)
                inside[y0:y1, x0:x1] = True
                assert np.array_equal(got.round_trip[("s", k, l)][inside], whole[inside])
                assert not got.round_trip[("s", k, l)][~inside].any()
            else:
                assert np.array_equal(got.round_trip[("s", k, l)], whole)


def test_field_window(head):
    """A window over the whole image is the plain field; a face window is the same steps on
    the cropped problem, with the identity (zero flow) outside."""
    from vhr.errors import InputError
    from vhr.recon.correspond import field_window

    tpl, Y, X, cams = head
    F = tpl.faces
    rX = [rasterize(c, X, F) for c in cams[:2]]
    c, v = coordinate_image(cams[0], rX[0], None, cams[1], rX[1], X, F)
    rng = np.random.default_rng(4)
    ik, il = (cv2.GaussianBlur(rng.random((64, 64)).astype(np.float32), (0, 0), 1.2) for _ in range(2))
    plain = correspondence_field(ik, il, c, v, blur_sigma_px=0.5)
    whole = correspondence_field(ik, il, c, v, blur_sigma_px=0.5, window=(0, 64, 0, 64))
    assert all(np.array_equal(getattr(plain, n), getattr(whole, n)) for n in ("field", "flow", "matching"))
    y0, y1, x0, x1 = win = field_window(rX[0].mask, 3)
    ys, xs = np.nonzero(rX[0].mask)
    assert win == (max(ys.min() - 3, 0), min(ys.max() + 4, 64), max(xs.min() - 3, 0), min(xs.max() + 4, 64))
    got = correspondence_field(ik, il, c, v, blur_sigma_px=0.5, window=win)
    s = (slice(y0, y1), slice(x0, x1))
    fc = warp.smooth_warp_field(c[s], v[s], blur_sigma_px=0.5)
    full = warp.identity_field(64, 64)
    full[s] = warp.concatenate(fc, warp.compute_flow(ik[s].copy(), warp.warp_image(il, fc)))
    assert np.array_equal(got.field, full)
    assert np.array_equal(got.flow, warp.to_flow(full))
    out = np.ones((64, 64), bool)
    out[s] = False
    assert not got.flow[out].any() and not got.matching[out].any() and got.valid_fraction == plain.valid_fraction
    # the matching confidence: the whole image's, away from the window's inner edges
    from vhr.recon.confidence import matching_confidence

    whole_match = matching_confidence(ik, il, got.flow)
    r = 9                                             # the blur's radius (4 sigma, sigma 2) + 1
    inner = np.zeros((64, 64), bool)
    inner[y0 + r * (y0 > 0):y1 - r * (y1 < 64), x0 + r * (x0 > 0):x1 - r * (x1 < 64)] = True
    assert inner.sum() > 100
    assert np.array_equal(got.matching[inner], whole_match[inner])
    with pytest.raises(InputError, match="window"):
        correspondence_field(ik, il, c, v, window=(y0 + 5, y1, x0, x1))


def test_head_rotation_matrix_is_the_pairwise_procrustes(head):
    """One world-frame fit composed with the cameras' rotations gives every pair's angle of the
    per-pair fit in camera coordinates (stereo: one mesh; reference: two meshes)."""
    from vhr.recon.confidence import relative_head_rotation_deg
    from vhr.recon.update import head_rotation_matrix

    tpl, Y, X, cams = head
    ids = np.arange(0, len(Y), 3)
    for A, B in ((X, X), (Y, X)):
        got = head_rotation_matrix(cams, A, cams, B, ids)
        ref = np.array([[relative_head_rotation_deg(ca.world_to_camera(A[ids]), cb.world_to_camera(B[ids]))
                         for cb in cams] for ca in cams])
        assert got.shape == (len(cams), len(cams))
        assert np.allclose(got, ref, rtol=0, atol=1e-6), np.abs(got - ref).max()
        assert ref.max() > 20


def test_stereo_pairs_do_not_depend_on_rounding():
    """mvs-12's symmetric layout gives equal head rotations (view 6 is as far from view 0 as
    from view 1): the pairs are the same whichever way rounding orders them, a tie goes to a
    pair already kept (no extra field), and the 20 degree bound holds at exactly 20."""
    from vhr.recon.update import head_rotation_matrix, select_stereo_pairs
    from vhr.stage.presets import load_rig
    from vhr.subject.template import load_template

    tpl = load_template()
    cams = list(load_rig("mvs-12", width=64))
    ang = head_rotation_matrix(cams, tpl.vertices, cams, tpl.vertices, np.arange(len(tpl.vertices)))
    base = select_stereo_pairs(ang, 20.0, 2)
    rng = np.random.default_rng(4)
    for _ in range(20):
        noise = rng.normal(0, 1e-11, ang.shape)
        assert select_stereo_pairs(ang + (noise + noise.T), 20.0, 2) == base
    kept = {(a, b) for a, b in base if a < b}
    assert (0, 6) in kept and (1, 6) not in kept and (5, 11) in kept and (4, 11) not in kept
    assert {(7, 8), (8, 9), (9, 10)} <= kept
    assert select_stereo_pairs(np.array([[0.0, 20.0, 50.0], [20.0, 0.0, 30.0], [50.0, 30.0, 0.0]]), 20.0, 0) == [(0, 1), (1, 0)]
