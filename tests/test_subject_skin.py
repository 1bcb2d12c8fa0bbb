"""Skin textures: albedo regions, flat pigment, displacement bands (seed 4.3, 4.6), render parts."""

import numpy as np

import vhr.subject as vs
from vhr.mesh import RenderPart
from vhr.subject.skin import make_skin, normal_map, split_bands, surface_maps

RES = 256


def test_textures_shapes_and_ranges():
    s = vs.make(1, "neutral", RES)
    assert s.albedo.shape == (RES, RES, 3) and s.albedo.dtype == np.float32
    assert 0 <= s.albedo.min() and s.albedo.max() <= 1
    for m in (s.roughness, s.displacement_mm, s.displacement_medium_mm, s.displacement_high_mm):
        assert m.shape == (RES, RES) and np.isfinite(m).all()
    assert np.allclose(s.displacement_medium_mm + s.displacement_high_mm, s.displacement_mm, atol=1e-6)


def test_skin_tone_follows_ethnicity():
    dark = vs.make(0, texture_res=128, identity=vs.Identity(ethnicity={"african": 1.0}))
    light = vs.make(0, texture_res=128, identity=vs.Identity(ethnicity={"caucasian": 1.0}))
    m = dark.skin.mask
    assert dark.albedo[m].mean() < 0.5 * light.albedo[m].mean()


def test_regions_lips_redder_mouth_dark():
    s = vs.make(2, "neutral", RES)
    sm = surface_maps(RES)
    lips = sm.regions["lips"] > 0.8
    face = (sm.regions["face"] > 0.8) & ~lips & sm.mask
    ratio = lambda m: (s.albedo[m][:, 0] / s.albedo[m][:, 1]).mean()  # noqa: E731
    assert ratio(lips) > ratio(face) * 1.2
    mouth = sm.part == vs.PARTS.index("mouth")
    assert s.albedo[mouth].mean() < s.albedo[face].mean()


def test_high_band_narrow_against_medium():
    s = vs.make(4, "brow-raise", 1024)
    m = s.skin.mask
    def spread(x):
        lo, hi = np.percentile(x[m], [1, 99])
        return hi - lo
    assert spread(s.displacement_high_mm) < 0.5 * spread(s.displacement_medium_mm)
    med, high = split_bands(s.displacement_mm)
    assert np.allclose(med, s.displacement_medium_mm) and np.allclose(high, s.displacement_high_mm)


def test_wrinkle_depth_follows_expression():
    sm = surface_maps(RES)
    P = sm.position_mm
    forehead = sm.mask & (P[..., 1] > 35) & (P[..., 1] < 55) & (np.abs(P[..., 0]) < 25) & (sm.normal[..., 2] > 0.5)
    n = vs.make(1, "neutral", RES).displacement_medium_mm[forehead]
    b = vs.make(1, "brow-raise", RES).displacement_medium_mm[forehead]
    assert np.ptp(b) > 1.5 * np.ptp(n)
    assert vs.make(1, "smile", RES).skin.wrinkle_weights["nasolabial"] > 0.5


def test_flat_pigment_is_flat_and_raised_moles_are_not():
    ident = vs.random_identity(3)
    with_spots = make_skin(3, ident, {}, 512)
    without = make_skin(3, ident, {}, 512, spots=False)
    res = 512
    P = surface_maps(res).position_mm
    diff = with_spots.displacement_mm - without.displacement_mm
    dalb = (without.albedo - with_spots.albedo).mean(-1)
    spots = with_spots.spots
    raised = [sp for sp in spots if sp.raised]
    flat = [sp for sp in spots if not sp.raised]
    assert len(flat) > 10 and len(raised) >= 2
    def texel(sp):
        return int((1 - sp.uv[1]) * res), int(sp.uv[0] * res)
    for sp in flat:
        r, c = texel(sp)
        near_raised = any(np.linalg.norm(P[r, c] - P[texel(q)]) < sp.radius_mm + q.radius_mm + 1 for q in raised)
        assert dalb[r, c] > 0.01                                   # darker pigment
        if not near_raised:
            assert diff[r, c] == 0.0                               # exactly no geometry
    assert np.mean([diff[texel(sp)] for sp in raised]) > 0.15       # raised moles are bumps


def test_normal_map_of_flat_displacement_is_up():
    n = normal_map(np.zeros((RES, RES), np.float32))
    assert np.allclose(n, [0.5, 0.5, 1.0])
    ramp = np.tile(np.linspace(0, 1, RES, dtype=np.float32), (RES, 1))
    assert normal_map(ramp)[..., 0][surface_maps(RES).mask].mean() < 0.5   # slope up in u tilts -s


def test_render_parts():
    s = vs.make(0, "jaw-open", RES)
    parts = s.render_parts()
    names = [p.name for p in parts]
    assert names == ["head", "mouth", "teeth-upper", "teeth-lower", "tongue", "eye-l", "eye-r"]
    head = parts[0]
    assert isinstance(head, RenderPart) and head.material.kind == "skin" and head.material.normal_map is not None
    assert len(head.vertices) > len(s.vertices[s.vertex_part == 0])     # split at UV seams
    assert parts[5].material.kind == "glossy" and parts[2].material.kind == "glossy"
    emb = s.render_parts(emboss=True, subdivisions=1)
    assert emb[0].material.normal_map is None and len(emb[0].faces) == 4 * len(head.faces)
    moved = s.transformed(np.eye(3), [0, 0, 1.0]).render_parts()
    assert np.allclose(moved[0].vertices, head.vertices + [0, 0, 1.0], atol=1e-6)


def test_displacement_parts_sum_to_total():
    """make_skin(parts=True): the per-component ground truth adds up to the displacement, and
    each part is where it belongs (pores dent, wrinkles only with their expression)."""
    s = vs.make(1, "smile", RES)
    sk, parts = make_skin(1, s.identity, s.expression, RES, parts=True)
    np.testing.assert_array_equal(sk.displacement_mm, s.displacement_mm)
    assert set(parts) == {"pores", "creases", "bumps", "raised_moles", "forehead", "crows_feet", "nasolabial"}
    np.testing.assert_allclose(sum(parts.values()), sk.displacement_mm, atol=1e-5)
    assert parts["pores"].max() <= 0 and parts["pores"].min() < -0.02
    assert parts["nasolabial"].min() < -0.3
