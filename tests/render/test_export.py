"""export-scene: Mitsuba XML + PLY that Mitsuba loads and its command line renders alike."""

import numpy as np
import pytest

from _stand_ins import CLOSE_CAMERA, drop_in_front, egg, stimulus, write_mesh
from cli.jobs import export_scene, render_stimulus
from outputs import images
from render.export import render_with_cli


def _read_rgb(path):
    import OpenEXR

    with OpenEXR.File(str(path), separate_channels=True) as f:
        ch = f.parts[0].channels
        return np.stack([np.array(ch[c].pixels, np.float64) for c in "RGB"], -1)


@pytest.mark.slow
def test01_exported_scene_loads_and_renders_like_fxgen(tmp_path, variant):
    import mitsuba as mi

    face = egg(4)
    path = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "drop.ply")
    stim = stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": path},), expressions=(),
                    camera=CLOSE_CAMERA,
                    render={"resolution": [64, 64], "spp": 16, "integrator": "path"})
    result = render_stimulus(stim, tmp_path / "ours", pair=False, face=face)
    ours = result.manifest.parent / result.images[0]["exr"]
    xml = export_scene(stim, tmp_path / "export", face=face)
    assert (tmp_path / "export" / "meshes" / "skin.ply").is_file()
    assert (tmp_path / "export" / "meshes" / "tear_drop.ply").is_file()
    loaded = mi.load_file(str(xml))
    assert {s.id() for s in loaded.shapes()} >= {"skin", "tear_drop"}
    cli_exr = tmp_path / "cli.exr"
    render_with_cli(xml, cli_exr, variant=variant)
    a = np.stack([images.read_exr(ours)[0][c] for c in "RGB"], -1).astype(np.float64)
    b = _read_rgb(cli_exr)
    assert a.shape == b.shape == (64, 64, 3)
    # Statistical agreement. Two independent renders of one scene differ by noise alone, so
    # the difference of 8x8-pixel block means must be within 5 sigma of zero, with sigma
    # estimated from the per-pixel differences in the block (sqrt(var / 64)); and the whole
    # image means within 5 sigma likewise.
    d = a - b
    blocks = d.reshape(8, 8, 8, 8, 3).transpose(0, 2, 1, 3, 4).reshape(64, 64, 3)
    mean = blocks.mean(axis=1)
    sigma = blocks.std(axis=1, ddof=1) / np.sqrt(64) + 1e-6
    assert np.all(np.abs(mean) < 5 * sigma + 1e-4)
    assert np.all(np.abs(d.mean(axis=(0, 1))) < 5 * d.std(axis=(0, 1)) / np.sqrt(d.size / 3) + 1e-5)


def test_tearpath_is_exported_as_path_with_a_warning(tmp_path, variant, caplog):
    """The command line has no ``tearpath``: the XML names ``path``, and the user is told."""
    face = egg(4)
    stim = stimulus(face, camera=CLOSE_CAMERA, render={"resolution": [32, 32], "spp": 4,
                                                       "integrator": "tearpath"})
    with caplog.at_level("WARNING"):
        xml = export_scene(stim, tmp_path / "export", face=face)
    text = xml.read_text()
    assert '<integrator type="path"' in text and "tearpath" not in text
    assert "tearpath" in caplog.text


def test03_exported_xml_declares_spp_resolution_and_seed_as_defaults(tmp_path, variant):
    """``mitsuba -D spp=4 -D resx=16 -D resy=12 scene.xml`` renders one file at any quality, as
    Mitsuba's own example scenes do; without defines the scene renders as fxgen set it."""
    face = egg(4)
    stim = stimulus(face, camera=CLOSE_CAMERA, seed=7,
                    render={"resolution": [40, 32], "spp": 9, "integrator": "path"})
    xml = export_scene(stim, tmp_path / "export", face=face)
    text = xml.read_text()
    for name, value in (("spp", 9), ("resx", 40), ("resy", 32), ("seed", 7)):
        assert f'<default name="{name}" value="{value}"/>' in text
        assert f'value="${name}"' in text
    render_with_cli(xml, tmp_path / "small.exr", variant=variant, spp=4, resolution=(16, 12))
    assert _read_rgb(tmp_path / "small.exr").shape == (12, 16, 3)
    render_with_cli(xml, tmp_path / "own.exr", variant=variant)
    assert _read_rgb(tmp_path / "own.exr").shape == (32, 40, 3)
