"""The normal map shades the displacement as the embossed geometry does (needs vhr.render)."""

import dataclasses

import numpy as np
import pytest

import vhr.subject as vs
from vhr.mesh import RenderPart


@pytest.mark.slow
def test_normal_map_matches_embossed_detail():
    from vhr.render import olat as render
    from vhr.stage import patterns
    from vhr.stage.presets import load_stage
    from vhr.subject.landmarks import frontal_camera

    s = vs.make(3, "brow-raise", 1024)
    flat = dataclasses.replace(s, skin=dataclasses.replace(s.skin, displacement_mm=np.zeros_like(s.displacement_mm)))
    dome = load_stage("ndt-931")
    cam = frontal_camera(s, 192, distance=0.6)
    pat = [patterns.olat(dome, 5)]

    def lum(parts):
        return render.render_patterns(parts, dome, cam, pat, spp=64)[0].mean(-1)

    nm = s.render_parts()
    base = [RenderPart(p.name, p.vertices, p.faces, p.uvs, p.normals,
                       dataclasses.replace(p.material, normal_map=None)) for p in nm]
    detail_nm = lum(nm) - lum(base)
    detail_geo = lum(s.render_parts(emboss=True)) - lum(flat.render_parts(emboss=True))
    crop = (slice(15, 85), slice(45, 150))                 # forehead with brow-raise wrinkles
    a, b = detail_nm[crop].ravel(), detail_geo[crop].ravel()
    assert np.corrcoef(a, b)[0, 1] > 0.6
    assert 0.5 < a.std() / b.std() < 2.0
