"""A tiny preview render: files, header, determinism, and the face actually in frame."""

import json

import numpy as np

from _stand_ins import preview
from outputs import images


def test01_preview_writes_exr_and_png_with_spec(tmp_path, egg_face, variant):
    views = preview(egg_face, tmp_path)
    assert [v["view"] for v in views] == ["frontal", "three_quarter"]
    for v in views:
        assert v["exr"] == tmp_path / f"{v['view']}.exr"
        chans, header = images.read_exr(v["exr"])
        assert set("RGBA") <= set(chans) and chans["R"].shape == (64, 64)
        assert header["variant"] == v["variant"] and header["spp"] == "4"
        spec = json.loads(header["fxgen_spec"])
        assert spec["camera"]["preset"] == v["view"] and spec["render"]["resolution"] == [64, 64]
        # The egg fills the middle of the frame and not the corners.
        assert chans["A"][32, 32] == 1.0 and chans["A"][0, 0] == 0.0
        assert chans["R"][32, 32] > 0.0
        assert v["png"].stat().st_size > 0


def test02_same_spec_twice_gives_identical_pixels(tmp_path, egg_face, variant):
    a = preview(egg_face, tmp_path / "a", views=("frontal",))
    b = preview(egg_face, tmp_path / "b", views=("frontal",))
    ca, _ = images.read_exr(a[0]["exr"])
    cb, _ = images.read_exr(b[0]["exr"])
    for c in "RGBA":
        assert np.array_equal(ca[c], cb[c])
