"""The command line: --version everywhere, exit code 2 and nothing written on bad input."""

import json
import subprocess
import sys

import pytest

from cli.main import build_parser, main
from fxgen import __version__

SUBCOMMANDS = ["info", "face", "preview", "mesh", "render", "animate", "export-scene", "study",
               "bench", "diff"]


def test01_every_subcommand_has_help_and_version(capsys):
    for cmd in [[]] + [[c] for c in SUBCOMMANDS]:
        with pytest.raises(SystemExit) as done:
            main(cmd + ["--version"])
        assert done.value.code == 0
        assert capsys.readouterr().out.strip() == f"fxgen {__version__}"
        with pytest.raises(SystemExit) as done:
            main(cmd + ["--help"])
        assert done.value.code == 0
        assert "usage: fxgen" in capsys.readouterr().out


def test02_parser_knows_the_subcommands():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(SUBCOMMANDS) <= set(sub.choices)


_IMPORT_ALL = """
import importlib, json, pkgutil, sys
import {package}
for m in pkgutil.walk_packages({package}.__path__, "{package}."):
    importlib.import_module(m.name)
print(json.dumps(sorted({{m.split(".")[0] for m in sys.modules}})))
"""


def _imported_by(package: str) -> set[str]:
    """Top-level packages in ``sys.modules`` after a fresh interpreter imports ``package`` and
    every module in it."""
    out = subprocess.run([sys.executable, "-c", _IMPORT_ALL.format(package=package)],
                         capture_output=True, text=True, check=True)
    return set(json.loads(out.stdout))


@pytest.mark.slow
def test03_fxgen_never_imports_the_renderer_and_the_spec_layer_no_geometry():
    """The layer rule at run time: every fxgen module imports neither render, outputs, cli,
    mitsuba nor drjit; the spec layer not even numpy; outputs never Mitsuba or render.
    (``lint-imports`` checks the same on every import statement; see test_layers_contracts.)"""
    assert not _imported_by("fxgen") & {"render", "outputs", "cli", "mitsuba", "drjit"}
    assert not _imported_by("fxgen.spec") & {"numpy", "scipy", "trimesh", "render", "mitsuba"}
    assert not _imported_by("outputs") & {"render", "cli", "mitsuba", "drjit", "trimesh"}


def test03b_import_linter_contracts_hold():
    """Every import statement, function-local ones included, obeys the layers (the contracts
    in pyproject.toml's [tool.importlinter]): a static check."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = ("import sys; from importlinter.cli import lint_imports; "
            "sys.exit(lint_imports(config_filename='pyproject.toml', no_cache=True))")
    done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Contracts: 4 kept, 0 broken." in done.stdout


def test04_unsupported_output_format_exit_2_nothing_written(tmp_path, capsys):
    out = tmp_path / "head.stl"
    assert main(["face", "--out", str(out)]) == 2  # refused before any head is built
    assert "unsupported mesh format '.stl'" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
    assert main(["face", "--seed", "-1", "--out", str(tmp_path / "h.ply")]) == 2
    assert "--seed (key 'face.seed')" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test05_shape_parameter_out_of_range_exit_2(tmp_path, capsys):
    out = tmp_path / "head.ply"
    assert main(["face", "--model", "procedural", "--param", "nose_length=1e6", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "nose_length" in err
    assert not out.exists()


def test05b_face_options_name_the_model_they_need(tmp_path, capsys):
    out = tmp_path / "head.ply"
    assert main(["face", "--param", "nose_length=50", "--out", str(out)]) == 2
    assert "--param sets the procedural head's shape: add --model procedural" in capsys.readouterr().err
    assert main(["face", "--identity", "0=4", "--out", str(out)]) == 2
    assert "--identity (key 'face.identity')" in capsys.readouterr().err
    assert main(["face", "--identity", "45=1", "--out", str(out)]) == 2
    assert "mode 45 is out of range (expected 0 to 39)" in capsys.readouterr().err
    assert main(["face", "--model", "procedural", "--identity", "0=1", "--out", str(out)]) == 2
    assert "drop --model procedural" in capsys.readouterr().err
    assert not out.exists()


def test06_unknown_shape_parameter_exit_2(tmp_path, capsys):
    assert main(["face", "--model", "procedural", "--param", "nose_lenght=1", "--out", str(tmp_path / "h.ply")]) == 2
    err = capsys.readouterr().err
    assert "nose_lenght" in err and "nose_length" in err


def test07_missing_user_mesh_exit_2(tmp_path, capsys):
    missing = tmp_path / "nobody.obj"
    assert main(["preview", "--face", str(missing), "--out", str(tmp_path / "out")]) == 2
    assert "nobody.obj" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test08_bad_number_is_an_argparse_error_exit_2(capsys):
    with pytest.raises(SystemExit) as done:
        main(["preview", "--spp", "0", "--out", "x"])
    assert done.value.code == 2
    assert "positive integer" in capsys.readouterr().err


def test09_info_names_the_auto_variant(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "auto variant" in out and "LLVM" in out


@pytest.mark.slow
@pytest.mark.parametrize("ext", [".ply", ".obj", ".glb"])
def test10_face_export_loads_back_with_its_landmarks(tmp_path, ext, capsys):
    """`fxgen face --out` then load_face on the file and its landmarks: the same skin, in order."""
    import numpy as np

    from fxgen.face.ict import ict_head
    from fxgen.face.loading import load_face

    out = tmp_path / f"head{ext}"
    assert main(["face", "--seed", "3", "--out", str(out)]) == 0
    assert "skin vertices" in capsys.readouterr().out
    lm = out.with_name("head.landmarks.json")
    back = load_face(out, lm)
    head = ict_head(seed=3)
    assert np.array_equal(back.skin.faces, head.skin.faces)
    assert np.allclose(back.skin.vertices, head.skin.vertices, atol=1e-3)  # float32 in GLB/PLY
    for name, point in head.landmarks.items():
        assert np.linalg.norm(back.landmarks[name] - point) < 1e-3


def test11_bad_landmarks_file_exit_2_nothing_written(tmp_path, capsys):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=9.0)  # a head in cm
    path = tmp_path / "head.ply"
    mesh.export(path)
    lm = tmp_path / "lm.json"
    out = tmp_path / "out"
    lm.write_text(json.dumps({"units": "furlong", "points": {"nose_tip": [0, 0, 9]}}))
    assert main(["preview", "--face", str(path), "--landmarks", str(lm), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "furlong" in err and "lm.json" in err
    lm.write_text(json.dumps({"units": "cm", "points": {"nose_tip": [0, 0, 12]}}))  # 30 mm off
    assert main(["preview", "--face", str(path), "--landmarks", str(lm), "--out", str(out)]) == 2
    assert "nose_tip" in capsys.readouterr().err
    assert not out.exists()


def test_error_messages_quote_values_verbatim(tmp_path, capsys):
    """A value that looks like console markup ([nan]) is printed as it is, and nothing is written."""
    spec = tmp_path / "stim.toml"
    spec.write_text("times = [nan]\n")
    assert main(["render", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "key 'times'" in err and "(got [nan])" in err
    assert not (tmp_path / "out").exists()


def test12_bad_expressions_and_identities_exit_2_naming_the_key(tmp_path, capsys):
    """An unknown blendshape (the valid ones listed), a weight beyond its range, an intensity
    below 0 and an identity weight beyond the model's range: one line naming the file and key,
    exit 2, nothing written."""
    out = tmp_path / "out"
    expr = tmp_path / "grin.toml"
    expr.write_text('description = "x"\n[[blendshapes]]\nname = "grin"\n'
                    'weights = { mouthGrin_L = 1.0 }\n')
    spec = tmp_path / "stim.toml"
    spec.write_text('expressions = ["grin.toml"]\n')
    assert main(["render", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "grin.toml" in err and "key 'blendshapes.0.weights'" in err
    assert "unknown blendshape 'mouthGrin_L'; valid names: browDown_L" in err
    expr.write_text('description = "x"\n[[blendshapes]]\nname = "grin"\n'
                    'weights = { mouthSmile_L = 1.5 }\n')
    assert main(["render", str(spec), "--out", str(out)]) == 2
    assert "mouthSmile_L = 1.5 is outside [0, 1]" in capsys.readouterr().err
    spec.write_text('expressions = [{ preset = "sad", intensity = -0.2 }]\n')
    assert main(["render", str(spec), "--out", str(out)]) == 2
    assert "key 'expressions[0].intensity'" in capsys.readouterr().err
    assert main(["preview", "--expression", "sad", "--intensity", "-1", "--out", str(out)]) == 2
    assert "--intensity -1: expected a number from 0" in capsys.readouterr().err
    spec.write_text("[face]\nidentity = [0.0, -3.5]\n")
    assert main(["render", str(spec), "--out", str(out)]) == 2
    assert "key 'face.identity'" in capsys.readouterr().err
    assert not out.exists()
