"""The results writer, tried from the command line as a user would: permissions that follow the
umask, the output place checked first, a study resumed after ``kill -9``, Ctrl-C, a folder that
belongs to one study, limits, and nothing half-written when something fails."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "render"))
from _stand_ins import CLOSE_CAMERA, drop_in_front, egg, write_mesh  # noqa: E402

from cli.main import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """An egg face (PLY + landmarks), two drops and a stimulus and a study that use them."""
    d = tmp_path_factory.mktemp("user-files")
    face = egg(4)
    face.skin.export(d / "egg.ply")
    (d / "egg.landmarks.json").write_text('{"units": "mm", "points": {"nose_tip": [0, 0, 90]}}')
    write_mesh(drop_in_front(face, 10.0, 5.0), d / "a.ply")
    write_mesh(drop_in_front(face, -12.0, -4.0, radius=3.0), d / "b.ply")
    cam = ", ".join(f"{k} = {json.dumps(v)}" for k, v in CLOSE_CAMERA.items())
    face_table = 'face = { mesh = "egg.ply", landmarks = "egg.landmarks.json" }'
    (d / "stim.toml").write_text(
        f'{face_table}\ntears = [{{ kind = "mesh", name = "drop", path = "a.ply" }}]\n'
        f"times = [0.0]\ncamera = {{ {cam} }}\nrender = {{ resolution = [32, 32], spp = 4 }}\n")
    tears = ", ".join(f'[{{ kind = "mesh", name = "drop", path = "{n}.ply" }}]' for n in "ab")
    (d / "study.toml").write_text(f"""
name = "resume"
[base]
camera = {{ {cam} }}
render = {{ resolution = [48, 48], spp = 64 }}
[factors]
faces = [ {{ mesh = "egg.ply", landmarks = "egg.landmarks.json" }} ]
tears = [ {tears}, {tears.replace('"drop"', '"drop2"')} ]
times = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
""")
    return d


def _fxgen(*args, cwd=None, **kw):
    return subprocess.run([sys.executable, "-m", "cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600, **kw)


def _leftovers(folder: Path) -> list[str]:
    """Staging folders and temporary files (hidden names), other than fxgen's own records: what
    a finished or stopped run must not leave."""
    out = []
    for p in folder.rglob("*"):
        parts = p.relative_to(folder).parts
        hidden = [x for x in parts if x.startswith(".")]
        if hidden and hidden != [".fxgen"] or (hidden and parts[0] != ".fxgen"):
            out.append("/".join(parts))
    return sorted(out)


@pytest.mark.slow
def test01_files_follow_the_umask(files, tmp_path, variant):
    for umask, mode in ((0o022, 0o644), (0o027, 0o640)):
        out = tmp_path / f"u{umask:o}"
        done = _fxgen("render", str(files / "stim.toml"), "--out", str(out), "--pair",
                      preexec_fn=lambda m=umask: os.umask(m))
        assert done.returncode == 0, done.stderr
        written = [p for p in out.iterdir() if p.is_file()]
        assert len(written) == 5  # two EXR, two PNG, the manifest
        assert {stat.S_IMODE(p.stat().st_mode) for p in written} == {mode}


def test02_the_output_place_is_checked_before_anything_else(files, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("in the way")
    spec = str(files / "stim.toml")
    for out, words in ((blocker, "a file is in the way"), (blocker / "sub", "is a file"),
                       (Path("/proc/fxgen/out"), "cannot write in /proc")):
        for cmd in (["render", spec], ["animate", spec], ["export-scene", spec],
                    ["study", str(files / "study.toml")], ["preview"]):
            assert main([*cmd, "--out", str(out)]) == 2, cmd
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and words in err and str(out) in err, (cmd, err)
    assert blocker.read_text() == "in the way"


def test02b_a_resumed_study_whose_stimuli_folder_is_read_only_is_refused_first(
        files, tmp_path, capsys, monkeypatch):
    """A resumed study writes into the folders it made before; one it cannot write in (a
    read-only mount, or permissions taken away: simulated here, since root writes anywhere) is
    named before anything renders."""
    import tempfile

    import outputs.results

    out = tmp_path / "resumed"
    (out / ".fxgen" / "records").mkdir(parents=True)
    (out / ".fxgen" / "study.json").write_text('{"study": "resume"}')
    (out / "stimuli").mkdir()
    real = tempfile.mkdtemp

    def mkdtemp(*args, dir=None, **kw):
        if dir is not None and Path(dir) == out / "stimuli":
            raise PermissionError(13, "Permission denied")
        return real(*args, dir=dir, **kw)

    monkeypatch.setattr(outputs.results.tempfile, "mkdtemp", mkdtemp)
    assert main(["study", str(files / "study.toml"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"cannot write in {out / 'stimuli'} (Permission denied)" in err and err.count("\n") == 1
    assert sorted(p.name for p in out.iterdir()) == [".fxgen", "stimuli"]
    assert not any((out / "stimuli").iterdir())


def _records(folder: Path) -> list[Path]:
    """The finished stimuli's records (not a record's temporary file while it is written)."""
    return [p for p in (folder / ".fxgen" / "records").glob("*.json") if not p.name.startswith(".")]


def _wait_for_record(folder: Path, proc, limit_s: float = 300.0) -> None:
    start = time.monotonic()
    while not _records(folder):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - start < limit_s
        time.sleep(0.02)


@pytest.mark.slow
def test03_a_killed_study_resumes_with_what_was_finished(files, tmp_path, variant):
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "cli", "study", str(files / "study.toml"),
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _wait_for_record(out, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = len(_records(out))
    assert 1 <= done_before < 4
    # as if killed while writing a record: its temporary file, half-written
    (out / ".fxgen" / "records" / ".3f6cc2e1d0e0a25c.k1ll3d.json").write_text('{"stimulus_id": "3f6')
    again = _fxgen("study", str(files / "study.toml"), "--out", str(out))
    assert again.returncode == 0, again.stderr
    assert f"{4 - done_before} of 4 stimuli rendered, {done_before} reused" in again.stdout
    manifest = json.loads((out / "manifest.json").read_text())
    assert len(manifest["pairs"]) == 24 and not _leftovers(out)


@pytest.mark.slow
def test04_ctrl_c_stops_with_one_line_and_no_partial_file(files, tmp_path, variant):
    out = tmp_path / "stopped"
    # 1024 spp: seconds of rendering are left after the first record, so Ctrl-C lands in a
    # render (at the study's 64 spp the rest could finish before the signal arrived)
    proc = subprocess.Popen([sys.executable, "-m", "cli", "study", str(files / "study.toml"),
                             "--out", str(out), "--spp", "1024"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    _wait_for_record(out, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("interrupted: ") and "of 4 stimuli complete; run again to finish" in lines[0]
    assert not _leftovers(out)
    records = len(_records(out))
    images = {p.stem for p in (out / "stimuli").glob("*.exr")}
    assert images == {p.stem for p in (out / "stimuli").glob("*.png")}  # whole images only
    assert int(lines[0].split()[1]) == records


def test05_a_folder_belongs_to_one_study(files, tmp_path, capsys):
    out = tmp_path / "owned"
    (out / ".fxgen").mkdir(parents=True)
    (out / ".fxgen" / "study.json").write_text('{"study": "someone_else"}')
    assert main(["study", str(files / "study.toml"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds study 'someone_else', not 'resume'" in err and "--replace" in err
    assert sorted(p.name for p in out.iterdir()) == [".fxgen"]


@pytest.mark.parametrize("args, words", [
    (["--resolution", "100000x100000"], "--resolution 100000x100000 (key 'render.resolution')"),
    (["--spp", "8"], "--spp 8 (key 'render.spp'): the multijitter sampler needs a square"),
    (["--times", "nan"], "--times (key 'times'): times must be finite"),
    (["--variant", "llvm_rgb"], "unknown variant 'llvm_rgb'"),
])
def test06_limits_are_checked_before_anything_renders(files, tmp_path, capsys, args, words):
    out = tmp_path / "o"
    assert main(["render", str(files / "stim.toml"), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize("body, words", [
    ("[render]\nspp = 1e12\n", "key 'render.spp'"),
    ("[render]\nspp = 10000000000000\n", "key 'render.spp': Input should be less than or equal to 4294967295"),
    ("seed = -1\n", "key 'seed': Input should be greater than or equal to 0"),
    ("[lights]\nenvironment = { kind = 'envmap', filename = 'fake.exr' }\n",
     "fake.exr is not an OpenEXR or Radiance HDR image"),
    ("expressions = ['huge.toml']\n", "huge.toml: key 'layers.0.amplitude_mm': Input should be less than or equal to 10"),
    # a valid OpenEXR header with half its pixels cut off: decoded whole before anything is built
    ("[lights]\nenvironment = { kind = 'envmap', filename = 'cut.exr' }\n",
     "key 'lights.environment.filename': {tmp}/cut.exr does not decode as an image"),
])
def test07_bad_values_in_a_spec_name_the_key(files, tmp_path, capsys, body, words):
    (tmp_path / "fake.exr").write_bytes((ROOT / "docs" / "images" / "preview.png").read_bytes())
    whole = (ROOT / "scenes" / "lights" / "softboxes.exr").read_bytes()
    (tmp_path / "cut.exr").write_bytes(whole[:len(whole) // 2])
    (tmp_path / "huge.toml").write_text(
        '[[layers]]\nname = "w"\namplitude_mm = 1e9\nx_scale_mm = 4.0\n'
        'region = { center = "nose_tip", extents_mm = [12.0, 10.0] }\n'
        '[[layers.terms]]\npattern = "cheek"\nparams = { alpha = 1.0, beta = 5.0 }\n')
    spec = tmp_path / "s.toml"
    spec.write_text(body)
    assert main(["render", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert words.format(tmp=tmp_path) in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test08_bad_command_line_values(files, tmp_path, capsys):
    spec = str(files / "stim.toml")
    for cmd, words in (
        (["animate", spec, "--fps", "0"], "--fps 0.0: expected frames per second"),
        (["preview", "--time", "nan", "--tear", "shed"], "--time nan: expected a finite number"),
        (["face", "--seed", "-1", "--out", str(tmp_path / "o" / "h.ply")], "--seed (key 'face.seed')"),
        (["face", "--model", "procedural", "--param", "nose_length=99", "--out", str(tmp_path / "o" / "h.ply")],
         "--param (key 'face.params')"),
    ):
        if cmd[0] != "face":
            cmd = [*cmd, "--out", str(tmp_path / "o")]
        assert main(cmd) == 2, cmd
        assert words in capsys.readouterr().err, cmd
        assert not (tmp_path / "o").exists()


def test09_frames_beyond_the_cap_are_refused_by_animate_like_mesh(files, tmp_path, capsys):
    with pytest.raises(SystemExit) as done:
        main(["animate", str(files / "stim.toml"), "--frames", "1000000000",
              "--out", str(tmp_path / "o")])
    assert done.value.code == 2
    assert "--frames: 1000000000 frames is more than MAX_FRAMES=2000" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test10_what_the_user_typed_is_printed_as_typed_never_as_markup(tmp_path, capsys):
    """Rich would turn ``[red]`` into a colour and ``:smile:`` into an emoji: a message must
    quote a file name or a value exactly."""
    name = tmp_path / "[red]x:smile:.obj"
    assert main(["preview", "--face", str(name), "--landmarks", str(tmp_path / "l.json"),
                 "--out", str(tmp_path / "o")]) == 2
    assert str(name) in capsys.readouterr().err
    assert main(["mesh", "--expression", "crying", "--times", "0:abc:1",
                 "--out", str(tmp_path / "o")]) == 2
    assert "times '0:abc:1': stop 'abc' is not a number" in capsys.readouterr().err
