"""The demo runs on the files shipped with the package (the shipped model and clips) and writes its outputs."""

from __future__ import annotations

import imageio.v3 as iio
import pytest

from kinetween.api import SHIPPED_MODEL, load_bvh
from kinetween.cli import main


@pytest.mark.skipif(not (SHIPPED_MODEL / "config.json").exists(), reason="no shipped model in this checkout")
def test_demo_writes_bvh_and_gifs(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "kinetween" in out and "interpolation" in out and " cm" in out
    inb = load_bvh(tmp_path / "inbetween.bvh")
    assert inb.num_frames == 50 and inb.fps == 15
    stitched = load_bvh(tmp_path / "stitch.bvh")
    assert stitched.fps == 30
    assert iio.improps(tmp_path / "comparison.gif", index=None).shape[0] == 50
