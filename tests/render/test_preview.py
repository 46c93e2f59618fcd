"""A tiny preview render: files, header, determinism, and the face actually in frame."""

import json

import numpy as np

from render import imageio
from render.preview import render_preview


def test01_preview_writes_exr_and_png_with_spec(tmp_path, egg_face, variant):
    choice, views = render_preview(egg_face, tmp_path, resolution=(64, 64), spp=4)
    assert [v.view for v in views] == ["frontal", "three_quarter"]
    for v in views:
        chans, header = imageio.read_exr(v.exr)
        assert set("RGBA") <= set(chans) and chans["R"].shape == (64, 64)
        assert header["variant"] == choice.variant and header["spp"] == "4"
        spec = json.loads(header["fxgen_spec"])
        assert spec["camera"]["preset"] == v.view and spec["render"]["resolution"] == [64, 64]
        # The egg fills the middle of the frame and not the corners.
        assert chans["A"][32, 32] == 1.0 and chans["A"][0, 0] == 0.0
        assert chans["R"][32, 32] > 0.0
        assert v.png.stat().st_size > 0


def test02_same_spec_twice_gives_identical_pixels(tmp_path, egg_face, variant):
    _, a = render_preview(egg_face, tmp_path / "a", views=("frontal",), resolution=(64, 64), spp=4)
    _, b = render_preview(egg_face, tmp_path / "b", views=("frontal",), resolution=(64, 64), spp=4)
    ca, _ = imageio.read_exr(a[0].exr)
    cb, _ = imageio.read_exr(b[0].exr)
    for c in "RGBA":
        assert np.array_equal(ca[c], cb[c])
