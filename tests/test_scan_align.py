"""A user's scan into vhr's frame (vhr.render.scan): units, landmark files, the alignment.

The synthetic scan is the digital human's skin exported in millimetres and moved by a known
rigid transform (a Z-up scanner, yawed and offset), with its exact landmarks in JSON, PTS
and LJSON; aligned, it must come back to vhr's frame within 1 mm.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from vhr.cli import main
from vhr.errors import InputError


@pytest.fixture(autouse=True)
def _quiet(monkeypatch):
    monkeypatch.setenv("VHR_NO_PROGRESS", "1")


def _rot(axis, deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


# scanner frame: Z up (a -90 deg turn about X), yawed 35 deg, tilted 8 deg, offset in mm
R_SCAN = _rot(2, 35.0) @ _rot(1, 8.0) @ _rot(0, 90.0)
T_SCAN_MM = np.array([120.0, -45.0, 910.0])


def _to_scan(x_m):
    return (np.asarray(x_m) * 1e3) @ R_SCAN.T + T_SCAN_MM


def _write_obj(path, v, uv, f):
    lines = [f"v {a:.5f} {b:.5f} {c:.5f}" for a, b, c in v] + [f"vt {a:.6f} {b:.6f}" for a, b in uv]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in np.asarray(f) + 1]
    path.write_text("\n".join(lines) + "\n")


def _scan_mesh(subject):
    """The skin and both eyes as one mesh with one texture atlas (skin left, eye right), as
    a scanner delivers a face: (vertices m, uvs, faces, atlas (H, W, 3) linear)."""
    parts = {p.name: p for p in subject.render_parts()}
    skin, eye = parts["head"].material.albedo, parts["eye-l"].material.albedo
    H, W = max(skin.shape[0], eye.shape[0]), skin.shape[1] + eye.shape[1]
    atlas = np.zeros((H, W, 3), np.float32)
    atlas[H - skin.shape[0]:, :skin.shape[1]] = skin
    atlas[H - eye.shape[0]:, skin.shape[1]:] = eye
    V, UV, F = [], [], []
    n = 0
    for name in ("head", "eye-l", "eye-r"):
        p = parts[name]
        img = skin if name == "head" else eye
        u0 = 0 if name == "head" else skin.shape[1]
        uv = np.c_[(u0 + p.uvs[:, 0] * img.shape[1]) / W, p.uvs[:, 1] * img.shape[0] / H]
        V.append(p.vertices)
        UV.append(uv)
        F.append(p.faces + n)
        n += len(p.vertices)
    return np.concatenate(V).astype(np.float64), np.concatenate(UV), np.concatenate(F), atlas


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """(folder, scan mesh in vhr's frame (metres), exact landmarks (68, 3) m)."""
    from types import SimpleNamespace

    from vhr.io.images import write_png
    from vhr.io.landmarks import write_landmarks
    from vhr.subject import make

    d = tmp_path_factory.mktemp("scan")
    s = make(0, "neutral", 256)
    V, UV, F, atlas = _scan_mesh(s)
    head = SimpleNamespace(vertices=V)
    _write_obj(d / "scan.obj", _to_scan(V), UV, F)
    write_png(d / "albedo.png", atlas)
    L = _to_scan(s.landmarks)
    for ext in ("json", "pts", "ljson"):
        write_landmarks(d / f"lm.{ext}", L)
    (d / "lm_dict.json").write_text(json.dumps({"landmarks": L.tolist()}))
    return d, head, s.landmarks


def _expected(head, landmarks):
    from vhr.render.scan import face_frame

    R, t = face_frame(landmarks)
    return np.asarray(head.vertices, np.float64) @ R.T + t


@pytest.mark.parametrize("lm", ["lm.json", "lm.pts", "lm.ljson", "lm_dict.json"])
def test_scan_comes_back_within_1mm(scan, lm):
    from vhr.render.subjects import resolve_subject

    d, head, L = scan
    parts, info = resolve_subject(str(d / "scan.obj"), str(d / "albedo.png"), units="mm",
                                  align=f"landmarks:{d / lm}")
    got = np.asarray(parts[0].vertices, np.float64)
    want = _expected(head, L)
    assert got.shape == want.shape
    assert np.abs(got - want).max() < 1e-3   # 1 mm (float32 vertices, 5-decimal OBJ in mm)
    al = info["alignment"]
    assert info["units"] == "mm" and al["scale"] == 1e-3 and al["source"].startswith("file:")
    # the composed transform undoes the scanner's: R_align @ R_SCAN is vhr's face frame rotation
    from vhr.render.scan import face_frame

    R_f, _ = face_frame(L)
    np.testing.assert_allclose(np.asarray(al["rotation"]) @ R_SCAN, R_f, atol=1e-6)


def test_frame_is_vhrs_on_the_digital_human():
    """Eye midpoint at the origin, eye axis +X, nose/mouth -Y, face +Z: the average identity
    keeps its orientation, the default subject within its 9.4 degree head pitch (landmarks
    on the visible surface, as on a scan)."""
    from vhr.render.scan import (
        EYES,
        FACE_PITCH_DEG,
        face_frame,
        reference_pitch_deg,
        surface_landmarks,
    )
    from vhr.subject import make

    assert abs(reference_pitch_deg() - FACE_PITCH_DEG) < 0.01
    s = make(0, "neutral", 64)
    L = surface_landmarks(s.render_parts(), s.landmarks)
    R, t = face_frame(L)
    Lv = L @ R.T + t
    assert np.abs(Lv[EYES].mean(0)).max() < 1e-9
    assert np.degrees(np.arccos((np.trace(R) - 1) / 2)) < 10.0
    assert abs(R[0, 0] - 1) < 1e-4                       # a pure pitch: the eye axis stays X
    assert Lv[48:68, 1].mean() < -0.05 and Lv[30, 2] > 0.01   # mouth below, nose tip in front
    assert 0.01 < L[EYES].mean(0)[2] < 0.02               # on the eyelids, in front of the eyeballs' centres


def test_units_scale_the_mesh(scan):
    from vhr.io.mesh import load_render_part, units_scale

    d, head, _ = scan
    assert units_scale("cm") == 0.01 and units_scale(None) == 1.0
    a = load_render_part(d / "scan.obj", d / "albedo.png", scale=units_scale("mm"))
    np.testing.assert_allclose(a.vertices, _to_scan(head.vertices) * 1e-3, atol=1e-5)


def _one_line(exc, *words):
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_bad_landmarks_and_units(scan, tmp_path):
    from vhr.render.subjects import resolve_subject

    d, _, _ = scan
    obj, alb = str(d / "scan.obj"), str(d / "albedo.png")
    L = np.loadtxt(d / "lm.pts", skiprows=3, max_rows=68)
    from vhr.io.landmarks import write_landmarks

    for ext in ("json", "pts", "ljson"):
        write_landmarks(tmp_path / f"short.{ext}", L[:67])
        with pytest.raises(InputError) as e:
            resolve_subject(obj, alb, units="mm", align=f"landmarks:{tmp_path / f'short.{ext}'}")
        _one_line(e, "'--align'", "67 points, not 68")
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "lm.txt").write_text("1 2 3")
    (tmp_path / "two.json").write_text(json.dumps([[0.0, 1.0]] * 68))
    for f, word in (("bad.json", "not valid JSON"), ("lm.txt", "unknown suffix"), ("missing.pts", "no such file"),
                    ("two.json", "2 coordinates per point")):
        with pytest.raises(InputError) as e:
            resolve_subject(obj, alb, units="mm", align=f"landmarks:{tmp_path / f}")
        _one_line(e, "'--align'", word)
    mirrored = L.copy()
    mirrored[36:42], mirrored[42:48] = L[42:48], L[36:42]
    write_landmarks(tmp_path / "mirror.json", mirrored)
    with pytest.raises(InputError) as e:
        resolve_subject(obj, alb, units="mm", align=f"landmarks:{tmp_path / 'mirror.json'}")
    _one_line(e, "iBUG 300-W order", "mirrored")
    with pytest.raises(InputError) as e:   # millimetre landmarks read as metres
        resolve_subject(obj, alb, units="m", align=f"landmarks:{d / 'lm.json'}")
    _one_line(e, "'--units'")
    with pytest.raises(InputError) as e:
        resolve_subject(obj, alb, units="km")
    _one_line(e, "'--units'", "mm, cm, m")
    with pytest.raises(InputError) as e:
        resolve_subject(obj, alb, align="magic")
    _one_line(e, "'--align'", "landmarks:")
    with pytest.raises(InputError) as e:
        resolve_subject("sphere", units="mm")
    _one_line(e, "'--units'", "mesh subject")


def test_cli_scene_export_aligned(scan, tmp_path, capsys):
    """The flags on a command: the exported PLY holds the aligned scan; bad flags exit 2."""
    import trimesh

    d, head, L = scan
    out = tmp_path / "exp"
    rc = main(["scene", "export", "--subject", str(d / "scan.obj"), "--albedo", str(d / "albedo.png"),
               "--units", "mm", "--align", f"landmarks:{d / 'lm.pts'}", "--res", "16", "--out", str(out), "-q"])
    assert rc == 0
    ply = sorted((out / "meshes").glob("*.ply"))
    assert len(ply) == 1
    v = np.asarray(trimesh.load(ply[0], process=False).vertices)
    assert np.abs(v - _expected(head, L)).max() < 1e-3
    capsys.readouterr()
    base = ["scene", "export", "--subject", str(d / "scan.obj"), "--albedo", str(d / "albedo.png"),
            "--out", str(tmp_path / "x")]
    with pytest.raises(SystemExit) as e:   # argparse: not one of the choices
        main([*base, "--units", "km"])
    assert e.value.code == 2 and "--units" in capsys.readouterr().err
    assert main([*base, "--units", "mm", "--align", f"landmarks:{tmp_path / 'none.json'}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'--align'" in err[0] and "no such file" in err[0]
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_align_auto_finds_the_face(scan):
    """dlib on renders of the scan (up to 26 views, then frontal in vhr's frame): the frame
    within 5 degrees and the eye midpoint within 5 mm of the alignment by the exact
    landmarks on the visible surface (:func:`vhr.render.scan.surface_landmarks`). Measured
    3.5 degrees and 3.1 mm; dlib's points alone, on a render in the exact frame, give 0.4-2.4
    degrees."""
    pytest.importorskip("dlib")
    from vhr.render.scan import EYES, face_frame, surface_landmarks
    from vhr.render.subjects import resolve_subject
    from vhr.subject import make

    d, head, _ = scan
    s = make(0, "neutral", 64)
    Ls = _to_scan(surface_landmarks(s.render_parts(), s.landmarks)) * 1e-3   # scan frame, metres
    parts, info = resolve_subject(str(d / "scan.obj"), str(d / "albedo.png"), units="mm", align="auto")
    R_f, _ = face_frame(Ls)
    R, t = np.asarray(info["alignment"]["rotation"]), np.asarray(info["alignment"]["translation"])
    ang = np.degrees(np.arccos(np.clip((np.trace(R @ R_f.T) - 1) / 2, -1, 1)))
    eye_err = np.linalg.norm(R @ Ls[EYES].mean(0) + t)
    print(f"auto alignment: rotation error {ang:.2f} deg, eye midpoint {eye_err * 1e3:.2f} mm")
    assert ang < 5.0 and eye_err < 5e-3


def test_recon_capture_of_a_scan(scan, tmp_path, capsys):
    """vhr recon capture takes a scan: images and calibration, no ground truth; --template
    and scan flags on a digital human are one-line errors."""
    from vhr.recon.captures import read_captures

    d, _, _ = scan
    scan_flags = ["--subject", str(d / "scan.obj"), "--albedo", str(d / "albedo.png"), "--units", "mm",
                  "--align", f"landmarks:{d / 'lm.ljson'}"]
    out = tmp_path / "cap"
    rc = main(["recon", "capture", *scan_flags, "--width", "24", "--views", "0,5", "--spp", "1", "--light", "uniform",
               "--out", str(out), "-q"])
    assert rc == 0
    caps = read_captures(out)
    assert caps.n_views == 2 and caps.ground_truth is None and max(float(i.max()) for i in caps.images) > 0
    assert caps.manifest["subject"]["kind"] == "mesh" and caps.manifest["subject"]["units"] == "mm"
    assert caps.manifest["subject"]["alignment"]["source"].startswith("file:")
    capsys.readouterr()
    assert main(["recon", "capture", *scan_flags, "--template", "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'--template'" in err[0]
    assert main(["recon", "capture", "--subject", "default", "--units", "mm", "--out", str(tmp_path / "u")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'--units'" in err[0]
