"""The light-stage scan's algebra (vhr.recon.photometric) and ``vhr recon scan``'s bad input.

Normals from gradient ratios on a known sphere (analytic, and one small polarized render),
diffuse/specular separation on a synthetic pair, the screened Poisson integration on a known
height field, and one-line errors (exit code 2) for folders without polarized pairs or with
mismatched pattern counts.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from vhr.errors import InputError
from vhr.recon.photometric import (
    albedo_from_full,
    diffuse_normals,
    diffuse_transmittance,
    fresnel_dielectric,
    gradient_ratio_vector,
    integrate_height,
    separate,
    slopes_in_frame,
    specular_normals,
)


@pytest.fixture
def np_rng():
    return np.random.default_rng(17)


def _angles(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1.0, 1.0)))


def _hemisphere_normals(rng, n=2000, view=(0.0, 0.0, 1.0), min_cos=0.2):
    v = np.asarray(view, float) / np.linalg.norm(view)
    nn = rng.normal(size=(n, 3))
    nn /= np.linalg.norm(nn, axis=1, keepdims=True)
    return nn[nn @ v > min_cos], v


def test_lambertian_gradient_ratios_recover_sphere_normals(np_rng):
    # Ma et al. 2007 eq. 3-4: under (1 + w_i) / 2 a Lambertian normal n reflects 1/2 + n_i / 3
    # of its full-sphere radiance; integrate it numerically over the lit hemisphere
    N, _ = _hemisphere_normals(np_rng, 300)
    w = np_rng.normal(size=(200_000, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    cos = np.maximum(N @ w.T, 0.0)                                          # (n, samples)
    full = cos.mean(1)
    grads = [(cos * (0.5 * (1.0 + w[:, i]))[None]).mean(1) for i in range(3)]
    albedo = 0.4
    stack = albedo * np.stack(grads + [full])
    assert np.allclose(gradient_ratio_vector(stack), 2.0 / 3.0 * N, atol=0.01)
    assert np.median(_angles(diffuse_normals(stack), N)) < 1.0
    exact = albedo * np.stack([0.5 + N[:, i] / 3.0 for i in range(3)] + [np.ones(len(N))])
    assert np.abs(diffuse_normals(exact) - N).max() < 1e-12


def test_specular_gradient_ratios_recover_mirror_normals(np_rng):
    # Ma et al. 2007 eq. 5-7: a mirror reflects the light from r = 2 (n.v) n - v; the ratio
    # gives r and the normal is the half vector of r and v
    for view in ((0.0, 0.0, 1.0), (0.6, 0.3, 0.74)):
        N, v = _hemisphere_normals(np_rng, 500, view)
        r = 2.0 * (N @ v)[:, None] * N - v[None]
        rho = np_rng.uniform(0.02, 0.08, len(N))
        stack = rho * np.stack([0.5 * (1.0 + r[:, i]) for i in range(3)] + [np.ones(len(N))])
        est = specular_normals(stack, np.broadcast_to(v, N.shape))
        assert np.abs(est - N).max() < 1e-9


def test_gradient_ratio_stack_shape_is_checked():
    with pytest.raises(InputError, match="x, y, z and full"):
        diffuse_normals(np.ones((3, 4)))


def test_separation_of_a_synthetic_pair(np_rng):
    # depolarized diffuse D splits half/half; the specular S keeps the LEDs' polarization
    # (parallel); the LED polarizers pass t of the unpolarized light
    D = np_rng.uniform(0.1, 0.8, (4, 8, 8))
    S = np_rng.uniform(0.0, 0.1, (4, 8, 8))
    for t in (0.5, 0.4):
        cross = t * 0.5 * D
        parallel = t * (0.5 * D + S)
        d, s = separate(cross, parallel, t)
        assert np.allclose(d, D) and np.allclose(s, S)
        # the sum rule: parallel + cross is t times the unpolarized radiance
        assert np.allclose(cross + parallel, t * (D + S))
    with pytest.raises(InputError, match="parallel"):
        separate(np.ones((4, 2)), np.ones((4, 3)))
    with pytest.raises(InputError, match="led_transmission"):
        separate(np.ones(2), np.ones(2), 0.0)


def test_albedo_fresnel_factors():
    assert abs(float(fresnel_dielectric(1.0, 1.4)) - ((0.4 / 2.4) ** 2)) < 1e-12
    assert float(fresnel_dielectric(0.0, 1.4)) == pytest.approx(1.0)
    t = diffuse_transmittance(1.4)
    assert 0.9 < t < 0.96
    assert albedo_from_full(0.5, 1.0, None) == 0.5
    assert float(albedo_from_full(0.5 * t * (1 - fresnel_dielectric(0.8, 1.4)), 0.8)) == pytest.approx(0.5)


def _height_field(n=64):
    yy, xx = np.mgrid[0:n, 0:n].astype(float)
    h = np.zeros((n, n))
    for cx, cy, s, a in ((20, 22, 3.0, 0.05), (40, 30, 2.0, -0.04), (30, 45, 5.0, 0.03), (48, 50, 1.5, -0.02)):
        h += a * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * s * s))
    return h


def test_poisson_integration_recovers_a_height_field(np_rng):
    h = _height_field()
    mask = np.zeros(h.shape, bool)
    mask[4:-4, 4:-4] = True
    gx = np.gradient(h, axis=1)
    gy = np.gradient(h, axis=0)
    est = integrate_height(gx, gy, mask, screen=1e-4)
    # a height field from its slopes is known up to a constant (the screening picks mean ~0)
    dev = lambda a: a[mask] - a[mask].mean()  # noqa: E731
    err = np.abs(dev(est) - dev(h))
    assert err.mean() < 0.05 * np.abs(dev(h)).mean()
    # the same through normals in a tilted base frame (slopes_in_frame), with noise and weights
    n0 = np.array([0.2, -0.1, 1.0])
    n0 /= np.linalg.norm(n0)
    tu = np.cross([0.0, 1.0, 0.0], n0)
    tu /= np.linalg.norm(tu)
    tv = np.cross(n0, tu)
    tu_mm, tv_mm = 0.25 * tu, -0.25 * tv                                  # texel steps, mm
    m = n0[None, None] - (gx / 0.25)[..., None] * tu[None, None] + (gy / 0.25)[..., None] * tv[None, None]
    m /= np.linalg.norm(m, axis=-1, keepdims=True)
    m_noisy = m + np_rng.normal(scale=1e-3, size=m.shape)
    m_noisy /= np.linalg.norm(m_noisy, axis=-1, keepdims=True)
    B = np.broadcast_to(n0, m.shape)
    sx, sy = slopes_in_frame(m_noisy, B, np.broadcast_to(tu_mm, m.shape), np.broadcast_to(tv_mm, m.shape))
    assert np.abs(sx - gx)[mask].mean() < 3e-4 and np.abs(sy - gy)[mask].mean() < 3e-4
    est2 = integrate_height(sx, sy, mask, weight=np.where(mask, 1.0, 0.0), screen=1e-4)
    assert np.abs(dev(est2) - dev(h)).mean() < 0.1 * np.abs(dev(h)).mean()
    # the screening removes what is longer than its cut-off: a tilt integrates to (almost) nothing
    tilt = integrate_height(np.full(h.shape, 0.01), np.zeros(h.shape), mask, screen=1.0)
    assert np.abs(tilt[mask]).max() < 0.01
    with pytest.raises(InputError, match="screen"):
        integrate_height(gx, gy, mask, screen=0.0)


@pytest.mark.parametrize("n", [48, 64])
def test_central_stencil_returns_fine_detail_of_gradient_made_slopes(np_rng, n):
    """Slopes made as normal maps are (np.gradient, central differences) of a field with
    texel-scale detail: the central stencil gives the field back (up to its constant and the
    2-texel waves, which a central difference does not see), the edge stencil blurs it."""
    from scipy.ndimage import gaussian_filter

    h = gaussian_filter(np_rng.normal(size=(n, n)), 1.0) + 0.3 * _height_field(n) / 0.05
    mask = np.zeros(h.shape, bool)
    mask[3:-3, 3:-3] = True
    mask[n // 2 - 4: n // 2 + 4, n // 2 - 4: n // 2 + 4] = False      # a hole
    gx, gy = np.gradient(h, axis=1), np.gradient(h, axis=0)
    dev = lambda a: a[mask] - a[mask].mean()  # noqa: E731
    ref = np.abs(dev(h)).mean()
    central = np.abs(dev(integrate_height(gx, gy, mask, screen=1e-6, stencil="central")) - dev(h)).mean()
    edge = np.abs(dev(integrate_height(gx, gy, mask, screen=1e-6, stencil="edge")) - dev(h)).mean()
    assert central < 0.02 * ref
    assert edge > 0.15 * ref
    with pytest.raises(InputError, match="stencil"):
        integrate_height(gx, gy, mask, stencil="forward")
    from vhr.recon.scan_fusion import ScanSettings

    with pytest.raises(InputError, match="'stencil'"):
        ScanSettings(stencil="forward")


def test_small_render_lambertian_sphere_ratios():
    """A small polarized render of a Lambertian sphere: the diffuse ratio vector is 2/3 of
    the true normal (linear fit over the sphere's centre) and the specular part is ~0."""
    import trimesh

    from vhr.mesh import Material, RenderPart
    from vhr.render.polarized import PolarizedSettings, render_polarized
    from vhr.stage.patterns import gradient
    from vhr.stage.presets import load_rig, load_stage

    R = 0.1
    m = trimesh.creation.icosphere(subdivisions=4, radius=R)
    parts = [RenderPart("s", m.vertices, m.faces, normals=m.vertex_normals,
                        material=Material(kind="diffuse", albedo=(0.5, 0.5, 0.5)))]
    cam = load_rig("mvs-12", width=48)[2]
    dome = load_stage("capture-sphere")
    st = PolarizedSettings(spp=32, sampler="multijitter")
    ims = [render_polarized(parts, dome, gradient(dome, a), cam, st) for a in ("x", "y", "z", "full")]
    D, S = separate(np.stack([i.cross for i in ims]), np.stack([i.parallel for i in ims]), st.led_transmission)
    H, W = cam.height, cam.width
    yy, xx = np.mgrid[0:H, 0:W]
    d = np.stack([xx.ravel(), yy.ravel(), np.ones(H * W)], 0).astype(float)
    d = (np.linalg.inv(cam.K) @ d).T @ cam.R
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = cam.center
    b = d @ o
    disc = b * b - (o @ o - R * R)
    P = o + (-b - np.sqrt(np.maximum(disc, 0)))[:, None] * d
    N = P / R
    ok = (disc > 0) & (np.sum(N * -d, 1) > 0.6)
    rv = gradient_ratio_vector(D.reshape(4, -1))[ok]
    A, *_ = np.linalg.lstsq(N[ok], rv, rcond=None)
    assert np.abs(A - 2.0 / 3.0 * np.eye(3)).max() < 0.03
    assert np.abs(D[3].ravel()[ok] / 0.5 - 1).mean() < 0.05          # albedo from the full pattern
    assert np.abs(S[3].ravel()[ok]).mean() < 0.01 * D[3].ravel()[ok].mean()


# -- the CLI's bad input ---------------------------------------------------------------------------
def _fake_capture(folder, polarization=True, drop=None):
    from vhr.io.images import write_exr
    from vhr.stage.calibration import write_rig
    from vhr.stage.presets import load_rig

    cams = load_rig("mvs-12", width=16)[:2]
    write_rig(folder / "calibration.yaml", cams)
    info = {"format": "vhr-captures", "version": 1, "views": [c.name for c in cams]}
    if polarization:
        info["polarization"] = {"axes": ["x", "y", "z", "full"], "led_transmission": 0.5}
        for a in ("x", "y", "z", "full"):
            for p in ("cross", "parallel"):
                for c in cams:
                    if drop == (a, p, c.name):
                        continue
                    write_exr(folder / "gradients" / f"{a}_{p}" / f"{c.name}.exr", np.zeros((16, 16), np.float32))
    (folder / "capture.json").write_text(json.dumps(info))
    return cams


def _run(argv, capsys):
    from vhr.cli import main

    rc = main(argv)
    return rc, capsys.readouterr().err.strip().splitlines()


def test_scan_without_polarized_pairs(tmp_path, capsys):
    _fake_capture(tmp_path / "cap", polarization=False)
    rc, err = _run(["recon", "scan", "--captures", str(tmp_path / "cap"), "--out", str(tmp_path / "o"), "-q"], capsys)
    assert rc == 2 and len(err) == 1 and "no polarized pairs" in err[0], err


def test_scan_missing_capture_folder(tmp_path, capsys):
    rc, err = _run(["recon", "scan", "--captures", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "-q"], capsys)
    assert rc == 2 and len(err) == 1 and "--captures" in err[0], err


def test_scan_mismatched_pattern_counts(tmp_path, capsys):
    _fake_capture(tmp_path / "cap", drop=("y", "parallel", "cam01"))
    rc, err = _run(["recon", "scan", "--captures", str(tmp_path / "cap"), "--out", str(tmp_path / "o"), "-q"], capsys)
    assert rc == 2 and len(err) == 1 and "mismatched pattern counts" in err[0] and "y_parallel=1" in err[0], err


def test_scan_missing_pattern_and_bad_res(tmp_path, capsys):
    _fake_capture(tmp_path / "cap")
    info = json.loads((tmp_path / "cap" / "capture.json").read_text())
    info["polarization"]["axes"] = ["x", "y", "full"]
    (tmp_path / "cap" / "capture.json").write_text(json.dumps(info))
    rc, err = _run(["recon", "scan", "--captures", str(tmp_path / "cap"), "--out", str(tmp_path / "o"), "-q"], capsys)
    assert rc == 2 and len(err) == 1 and "missing ['z']" in err[0], err
    rc, err = _run(["recon", "scan", "--captures", str(tmp_path / "cap"), "--out", str(tmp_path / "o"), "--res", "100",
                    "-q"], capsys)
    assert rc == 2 and len(err) == 1 and "power of two" in err[0], err


def test_scan_cli_end_to_end_small(tmp_path, capsys):
    """A tiny polarized capture of the default subject (2 views, 64-px sensors cropped to the
    face, 2 spp) through ``vhr recon scan``: every map written, finite, the seen face's
    normals unit vectors facing the cameras' side."""
    from vhr.io.images import read_exr
    from vhr.render.crop import crop_rig, face_points
    from vhr.render.polarized import PolarizedSettings, write_polarized_captures
    from vhr.stage.presets import load_rig, load_stage
    from vhr.subject import from_spec

    subj = from_spec("default")
    cams = crop_rig(load_rig("mvs-12", width=96)[2:4], "face", face_points(subj))
    write_polarized_captures(tmp_path / "cap", subj.render_parts(), load_stage("capture-sphere"), cams,
                             PolarizedSettings(spp=2), subject_info={"spec": "default"}, show_progress=False)
    rc, err = _run(["recon", "scan", "--captures", str(tmp_path / "cap"), "--out", str(tmp_path / "scan"),
                    "--res", "64", "-q"], capsys)
    assert rc == 0, err
    for name in ("normals_specular.exr", "normals_diffuse.exr", "albedo.exr", "displacement_mm.exr"):
        img = np.asarray(read_exr(tmp_path / "scan" / name))
        assert img.shape[:2] == (64, 64) and np.isfinite(img).all(), name
    d = np.load(tmp_path / "scan" / "scan.npz")
    seen = d["seen"]
    assert seen.sum() > 200
    n = d["specular_normals"][seen]
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-4)
    assert np.median(n[:, 2]) > 0.5                    # the face looks towards +Z, the cameras' side
    assert np.median(d["albedo"][seen]) > 0.05
    assert json.loads((tmp_path / "scan" / "scan.json").read_text())["res"] == 64


def test_scan_evaluate_bad_polarization(tmp_path, capsys):
    from vhr.recon.scan_evaluate import run

    with pytest.raises(InputError, match="'--polarization'"):
        run(str(tmp_path / "o"), fast=True, polarization="circular", printer=lambda *_: None)
    from vhr.cli import main

    with pytest.raises(SystemExit) as exc:        # argparse's choices
        main(["recon", "scan-evaluate", "--fast", "--out", str(tmp_path / "o"), "--polarization", "linear"])
    assert exc.value.code == 2 and "--polarization" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
