"""The input-texel ceiling (vhr.meso.ceiling): known answers and errors."""

import numpy as np
import pytest

from vhr.cli import main
from vhr.errors import InputError
from vhr.meso.ceiling import texel_ceiling


def test_ceiling_grows_with_the_sr_factor():
    c = texel_ceiling([3], ["neutral", "smile"], 512, factors=(1, 2, 4, 8))
    assert c.zero_mm > 0 and c.zero_pigment_mm > 0
    r = {row.factor: row for row in c.rows}
    assert r[1].l1_mm == 0 and r[1].ratio == 0                     # the atlas itself holds everything
    ratios = [r[f].ratio for f in (1, 2, 4, 8)]
    assert all(a < b for a, b in zip(ratios, ratios[1:])), ratios   # coarser input, less of the map
    assert 0 < r[2].ratio < 1 and 0 < r[2].ratio_pigment < 1
    assert np.isclose(r[4].input_texel_mm, 4 * c.mm_per_texel)
    assert np.isclose(r[2].ratio, r[2].l1_mm / c.zero_mm)
    assert c.samples == ((3, "neutral"), (3, "smile"))


def test_ceiling_errors(capsys):
    with pytest.raises(InputError, match="expressions"):
        texel_ceiling([3], ["grin"], 256)
    with pytest.raises(InputError, match="factors"):
        texel_ceiling([3], ["neutral"], 256, factors=(3,))
    assert main(["meso", "ceiling", "--res", "256", "--expressions", "grin", "-q"]) == 2
    assert "--expressions" in capsys.readouterr().err
    assert main(["meso", "ceiling", "--res", "300", "-q"]) == 2
    assert main(["meso", "ceiling", "--res", "256", "--identities", "3", "--expressions", "neutral",
                 "--factors", "2,4", "-q"]) == 0
    out = capsys.readouterr().out
    assert "zero map L1" in out and "SR factor" in out
