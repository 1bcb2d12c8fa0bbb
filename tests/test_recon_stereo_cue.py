"""Seeds 3.4.1 + 3.4.2 chained on a known scene: a textured plane seen by two cameras.

The current estimate is the plane 1 cm too close; the mesh-based warp field, DIS flow on the
warped image, the concatenated correspondence, the stereo confidence and the eq 3.2 solve
must put the vertices back on the true plane.
"""

import cv2
import numpy as np

from vhr.recon.confidence import stereo_confidence
from vhr.recon.triangulation import CuePair, triangulate_cues
from vhr.recon.warp import (
    compute_flow,
    concatenate,
    identity_field,
    smooth_warp_field,
    to_flow,
    warp_image,
)
from vhr.stage.camera import Camera

HALF = 0.3          # texture covers [-0.3, 0.3]^2 m of the plane z = 0
TEX = 512


def plane_hits(cam, z0):
    H, W = cam.height, cam.width
    o, d = cam.rays(identity_field(H, W).reshape(-1, 2))
    t = (z0 - o[:, 2]) / d[:, 2]
    return (o + t[:, None] * d).reshape(H, W, 3)


def render(cam, texture):
    X = plane_hits(cam, 0.0)
    tex = ((X[..., :2] + HALF) / (2 * HALF) * (TEX - 1)).astype(np.float32)
    return cv2.remap(texture, tex[..., 0], tex[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def mesh_warp_field(cam_k, cam_l, z_est):
    """Rasterise the estimated plane into view k, writing view l's projected coordinates."""
    X = plane_hits(cam_k, z_est)
    coords = cam_l.project(X.reshape(-1, 3)).reshape(X.shape[0], X.shape[1], 2).astype(np.float32)
    return smooth_warp_field(coords, np.ones(coords.shape[:2], bool), blur_sigma_px=1.0)


def test_warp_flow_triangulate_recovers_the_true_plane():
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.random((TEX, TEX)).astype(np.float32), (0, 0), 1.5)
    cams = [Camera.look_at(n, (x, 0.02, 0.8), (0, 0, 0), width=192, height=192, fov_deg=25)
            for n, x in (("k", 0.12), ("l", -0.12))]
    img = [render(c, texture) for c in cams]
    z_est = 0.01
    full = []
    for a, b in ((0, 1), (1, 0)):
        field = mesh_warp_field(cams[a], cams[b], z_est)
        warped = warp_image(img[b], field)
        full.append(concatenate(field, compute_flow(img[a], warped, "dis")))
    g = np.linspace(-0.05, 0.05, 15)
    gx, gy = np.meshgrid(g, g)
    est = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, z_est)]
    p_k = cams[0].project(est)
    p_l, s = stereo_confidence(cams[0], cams[1], p_k, to_flow(full[0]), to_flow(full[1]))
    assert (s > 0.5).mean() > 0.8
    out = triangulate_cues(cams, [CuePair(0, 1, p_k, p_l, s)], [], gamma=1.0)
    good = out.valid & (s > 0.5)
    err = np.abs(out.points[good, 2])            # the true plane is z = 0
    assert np.median(err) < 5e-4 and np.percentile(err, 90) < 1e-3
    # before the update the vertices were 1 cm off; the update is not the identity
    assert np.abs(est[:, 2]).min() == z_est
