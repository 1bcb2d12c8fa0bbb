"""Skin textures: albedo regions, flat pigment, displacement bands (seed 4.3, 4.6), render parts."""

import numpy as np
import pytest

import vhr.subject as vs
from vhr.errors import InputError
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
    """Lips: several times the skin's blood, a fraction of its melanin; redder (R/G) than the
    face, clearly so on light skin (on dark skin melanin already reddens the skin, seed 2 is
    mostly asian); the mouth interior darker."""
    sm = surface_maps(RES)
    lips = sm.regions["lips"] > 0.8
    face = (sm.regions["face"] > 0.8) & ~lips & sm.mask
    ratio = lambda s, m: (s.albedo[m][:, 0] / s.albedo[m][:, 1]).mean()  # noqa: E731
    s = vs.make(2, "neutral", RES)
    assert ratio(s, lips) > ratio(s, face) * 1.05
    assert s.skin.hemoglobin[lips].mean() > 3 * s.skin.hemoglobin[face].mean()
    assert s.skin.melanin[lips].mean() < 0.6 * s.skin.melanin[face].mean()
    light = vs.make(2, texture_res=RES, identity=vs.Identity(ethnicity={"caucasian": 1.0}))
    assert ratio(light, lips) > ratio(light, face) * 1.2
    hm = surface_maps(s.head_skin.res, "head")
    mouth = hm.part == vs.PARTS.index("mouth")                          # the mouth interior: head atlas
    assert mouth.sum() > 20 and s.head_skin.albedo[mouth].mean() < s.albedo[face].mean()


def test_high_band_narrow_against_medium():
    """Seed fig. 4.2: the high band sits in a narrow range, the medium band (the folds) spreads
    wider (0.1-99.9 percentiles of the skin texels). Not asserted for brow-raise: its forehead
    lines are 1.4 mm wide (FWHM), and at 1K half of their depth falls in the high band."""
    for seed, expr in ((4, "neutral"), (2, "smile")):
        s = vs.make(seed, expr, 1024)
        m = s.skin.mask
        hi, med = (np.ptp(np.percentile(x[m], [0.1, 99.9])) for x in (s.displacement_high_mm,
                                                                         s.displacement_medium_mm))
        assert hi < 0.65 * med      # the pores (to 0.1 mm deep on the nose) are all high band at 1K
    s = vs.make(4, "brow-raise", 1024)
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
    spots = [sp for sp in with_spots.spots if sp.kind != "vessel"]
    raised = [sp for sp in spots if sp.raised]
    flat = [sp for sp in spots if not sp.raised]
    assert len(flat) > 10 and len(raised) >= 1
    from scipy.spatial import cKDTree

    m = surface_maps(res).mask
    ids = np.flatnonzero(m.ravel())
    tree = cKDTree(P.reshape(-1, 3)[ids])

    def texel(sp):
        return divmod(int(ids[tree.query(np.asarray(sp.position_mm))[1]]), res)

    flat = [sp for sp in flat if tree.query(np.asarray(sp.position_mm))[0] < 0.3]   # on the face chart
    assert len(flat) > 10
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
    assert names == ["face", "head", "mouth", "teeth-upper", "teeth-lower", "tongue", "eye-l", "eye-r"]
    face, head = parts[0], parts[1]
    for p in (face, head):
        assert isinstance(p, RenderPart) and p.material.kind == "skin" and p.material.normal_map is not None
    assert face.material.albedo.shape[0] == RES and head.material.albedo.shape[0] == RES // 4 or RES // 4 < 64
    assert len(face.vertices) + len(head.vertices) > len(s.vertices[s.vertex_part == 0])     # split at UV seams
    assert parts[6].material.kind == "glossy" and parts[3].material.kind == "glossy"
    emb = s.render_parts(emboss=True, subdivisions=1)
    assert emb[0].material.normal_map is None and len(emb[0].faces) == 4 * len(face.faces)
    assert len(emb[1].faces) == len(head.faces)                           # only the face chart is embossed
    head = face
    moved = s.transformed(np.eye(3), [0, 0, 1.0]).render_parts()
    assert np.allclose(moved[0].vertices, head.vertices + [0, 0, 1.0], atol=1e-6)


def test_displacement_parts_sum_to_total():
    """make_skin(parts=True): the per-component ground truth adds up to the displacement, and
    each part is where it belongs (pores dent, wrinkles only with their expression)."""
    s = vs.make(1, "smile", RES)
    sk, parts = make_skin(1, s.identity, s.expression, RES, parts=True)
    np.testing.assert_array_equal(sk.displacement_mm, s.displacement_mm)
    assert set(parts) == {"pores", "creases", "raised_moles", "forehead", "crows_feet", "nasolabial"}
    np.testing.assert_allclose(sum(parts.values()), sk.displacement_mm, atol=1e-5)
    assert parts["pores"].max() <= 0 and parts["pores"].min() < -0.02
    assert parts["nasolabial"].min() < -0.3


def test_base_relief_is_in_the_mesh_not_the_map():
    """The low relief (30 um RMS, 7 mm correlation) displaces the skin vertices along their
    normals, the same material points for every expression, and is absent from the map."""
    from vhr.subject.skin import base_relief_mm
    from vhr.subject.template import load_template

    t = load_template()
    sv = t.skin_vertices
    p = t.vertices[sv] * 1000.0
    r = base_relief_mm(3, p)
    assert 0.025 < r.std() < 0.035 and abs(r.mean()) < 0.01
    assert not np.allclose(r, base_relief_mm(4, p))
    # smooth at the 7 mm scale: neighbours within 1 mm agree far better than far-apart points
    d = np.linalg.norm(p[:, None] - p[None, :200], axis=-1)
    near = (d > 0) & (d < 1.0)
    far = d > 30.0
    dr = np.abs(r[:, None] - r[None, :200])
    assert dr[near].mean() < 0.2 * dr[far].mean()
    # in the geometry: make() = the relief-free pose + relief along the normals
    import vhr.subject.subject as ss

    s = vs.make(3, "smile", RES)
    ident, v_id, piv, esc = ss._identity_shape(3)
    from vhr.subject.expression import expression_offsets

    v0 = v_id + expression_offsets(s.expression, ident, t.n_vertices)
    off = (s.vertices - v0)[sv] * 1000.0
    moved = np.abs(off).sum(1) > 1e-9
    # the eyelid clearance moves a few lids further; everywhere else the offset is the relief
    from vhr.mesh import vertex_normals

    n = vertex_normals(v0, t.faces[t.face_part <= 1])[sv]
    along = (off * n).sum(1)
    ok = np.abs(along - r) < 1e-6
    assert ok.mean() > 0.95 and moved.mean() > 0.95


def test_micro_occlusion_known_answers():
    """Horizon-based visibility of the relief: 1 on a flat map, cos^2 of the horizon
    elevation across a straight groove (the four directions that cross it see the wall, the
    ones along it see the sky), darker for a deeper groove; the bounce-lit albedo lies
    between a V and a."""
    from vhr.subject.skin import _texel_mm, micro_occlusion, occluded_albedo

    res = 256
    np.testing.assert_allclose(micro_occlusion(np.zeros((res, res), np.float32)), 1.0)
    lu = lv = np.full((res, res), _texel_mm(res, "face"))
    # a vertical step wall 0.2 mm high one texel to the right of column c: the texel at c sees it
    # at one texel in +u, and diagonally at sqrt(2) texels
    d = np.zeros((res, res), np.float32)
    c = res // 2
    d[:, c + 1:] = 0.2
    v = micro_occlusion(d, radius_mm=1e3)
    r = res // 2
    t_u = 0.2 / lu[r, c]
    t_d = 0.2 / np.hypot(lu[r, c], lv[r, c])
    expect = (5 + 1 / (1 + t_u ** 2) + 2 / (1 + t_d ** 2)) / 8
    assert abs(v[r, c] - expect) < 1e-5
    deeper = d * 2
    assert micro_occlusion(deeper, radius_mm=1e3)[r, c] < v[r, c]
    a = np.full((4, 4, 3), 0.5, np.float32)
    vis = np.full((4, 4), 0.8, np.float32)
    lit = occluded_albedo(a, vis)
    assert np.all(lit < a) and np.all(lit > a * vis[..., None])
    np.testing.assert_allclose(occluded_albedo(a, np.ones((4, 4))), a)
    with pytest.raises(InputError):
        micro_occlusion(d, directions=6)


def test_stubble_grows_from_the_pores():
    """A shaved hair's dot is centred on a follicle (a pore): every dotted point lies within
    STUBBLE_DOT_MM of a pore, and most pores in the sampled area carry a dot."""
    from scipy.spatial import cKDTree

    from vhr.subject.pores import Pores
    from vhr.subject.skin import STUBBLE_DOT_MM, STUBBLE_SHARE, stubble_dots

    rng = np.random.default_rng(0)
    centres = np.c_[rng.uniform(0, 20, (400, 2)), np.zeros(400)]
    n = np.tile([0.0, 0.0, 1.0], (400, 1))
    pores = Pores(centres, n, np.full(400, 0.1), np.full(400, 0.05), np.zeros(400, int))
    pts = np.c_[rng.uniform(0, 20, (200000, 2)), np.zeros(200000)]
    on = stubble_dots(pts, pores, seed=3)
    d, j = cKDTree(centres).query(pts[on])
    assert on.any() and d.max() < STUBBLE_DOT_MM
    dotted = np.unique(j).size / len(centres)
    assert abs(dotted - STUBBLE_SHARE) < 0.08, dotted
    assert np.array_equal(on, stubble_dots(pts, pores, seed=3))          # seeded
    head = stubble_dots(pts, None, seed=3)                                # no pores: a cellular pattern
    assert 0.0 < head.mean() < 0.2
