"""Studies on worker processes (cli/workers.py): the same bytes on 2 local workers and on a Dask
LocalCluster started here, a killed worker retried, a failing stimulus reported while the rest
go on, NaN samples dropped, bad addresses and worker counts refused before anything is
written, and --dry-run."""

import contextlib
import hashlib
import json
import socket
import threading
import time

import numpy as np
import pytest
from _stand_ins import CLOSE_CAMERA, drop, drop_in_front, egg, write_mesh

from cli.jobs import plan_study, run_study
from cli.main import main
from fxgen.errors import InputError

pytest.importorskip("distributed")

STUDY = """
name = "workers"
description = "two expressions x two tears on the bald built-in head"
[base]
camera = {{ preset = "eye_closeup_l" }}
render = {{ preset = "stimulus", resolution = [32, 32], spp = 4, variance = {variance} }}
[factors]
faces = [ {{ seed = 3, skin_tone = 0.35, hair = [] }} ]
expressions = [ [], ["sad"] ]
tears = [ ["shed_left"], ["drip_left"] ]
times = [0.45]
"""


def _study(tmp_path, variance=False):
    path = tmp_path / "workers.toml"
    path.write_text(STUDY.format(variance="true" if variance else "false"))
    return path


def _files(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted((folder / "stimuli").iterdir())}


def _rows(folder):
    m = json.loads((folder / "manifest.json").read_text())
    return [{k: v for k, v in r.items() if k != "render_seconds"} for r in m["images"]], m["pairs"]


@pytest.fixture(scope="module")
def on_two_workers(tmp_path_factory, variant):
    tmp = tmp_path_factory.mktemp("workers")
    path = _study(tmp, variance=True)
    info = run_study(path, tmp / "two", workers=2)
    return path, tmp, info


@pytest.mark.slow
def test01_two_local_workers_and_a_dask_cluster_give_the_same_bytes(on_two_workers, variant):
    """Stimuli sharing without-tear images are one task (here one per expression); each image
    is written once; a LocalCluster started here (same threads per worker) gives every file
    to the bit, and the rows record the configuration."""
    from distributed import LocalCluster

    path, tmp, two = on_two_workers
    assert two["rendered"] == 4 and two["images"] == 6 and two["pairs"] == 4 and not two["failed"]
    assert two["rendered_on"] == "2 local worker processes"
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    try:
        dask = run_study(path, tmp / "dask", scheduler=cluster.scheduler_address)
    finally:
        cluster.close()
    assert dask["rendered_on"] == cluster.scheduler_address
    assert _files(tmp / "two") == _files(tmp / "dask")
    rows_two, pairs_two = _rows(tmp / "two")
    rows_dask, pairs_dask = _rows(tmp / "dask")
    assert rows_two == rows_dask and pairs_two == pairs_dask
    assert len(rows_two) == 6 and len({r["image_id"] for r in rows_two}) == 6
    assert {r["threads"] for r in rows_two} == {max(1, len(__import__("os").sched_getaffinity(0)) // 2)}
    run = json.loads((tmp / "two" / "run.json").read_text())
    assert [c["variant"] for c in run["configurations"]] == [variant]
    # The workers' own seconds: Mitsuba's renders among them.
    assert run["worker_stages_s"]["render"] > 0 and run["worker_stages_s"]["scene_load"] > 0


@pytest.mark.slow
def test02_in_this_process_the_images_pass_the_statistical_test(on_two_workers, variant):
    """In this process Dr.Jit has all the cores (another configuration): the images may differ
    in the last bits of a few samples, and pass fxgen diff's test of two noisy renders."""
    path, tmp, _ = on_two_workers
    here = run_study(path, tmp / "here")
    assert here["rendered_on"] == "this process" and here["images"] == 6
    assert set(_files(tmp / "here")) == set(_files(tmp / "two"))
    assert main(["diff", str(tmp / "here"), str(tmp / "two"), "--stat", "welch"]) == 0


@pytest.mark.slow
def test03_a_worker_killed_mid_task_is_retried(on_two_workers, tmp_path, monkeypatch, variant):
    from cli.workers import KILL_ONCE_ENV

    path, tmp, _ = on_two_workers
    marker = tmp_path / "died"
    monkeypatch.setenv(KILL_ONCE_ENV, str(marker))
    info = run_study(path, tmp_path / "out", workers=2)
    assert marker.is_file()  # a worker died in its task (after its without-tear images)
    assert info["rendered"] == 4 and not info["failed"]
    assert _files(tmp_path / "out") == _files(tmp / "two")


def test04_a_failing_stimulus_is_reported_and_the_rest_go_on(tmp_path, variant, capsys):
    """A tear through the skin fails its stimulus (named, with the error); the other stimulus
    is complete; the CLI's exit code is 2 (bad input)."""
    face = egg(4)
    good = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "good.ply")
    sunk = write_mesh(drop([0.0, 0.0, 88.0], radius=3.0), tmp_path / "sunk.ply")
    cam = ", ".join(f"{k} = {json.dumps(v)}" for k, v in CLOSE_CAMERA.items())
    path = tmp_path / "s.toml"
    path.write_text(f"""
name = "partly"
[base]
camera = {{ {cam} }}
render = {{ resolution = [16, 16], spp = 1 }}
[factors]
tears = [ [{{ kind = "mesh", name = "good", path = "{good}" }}], [{{ kind = "mesh", name = "sunk", path = "{sunk}" }}] ]
times = [0.0]
""")
    info = run_study(path, tmp_path / "out", face=face)
    assert info["rendered"] == 1 and len(info["failed"]) == 1
    f = info["failed"][0]
    assert f["bad_input"] and "tear 'sunk' intersects the skin" in f["error"]
    m = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert len(m["pairs"]) == 1 and len(m["images"]) == 2
    assert {r["image_id"] for r in m["images"]} == {m["pairs"][0]["with_image"],
                                                    m["pairs"][0]["without_image"]}
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["failed"][0]["stimulus_id"] == f["stimulus_id"]
    # All failing: nothing kept, the error raised.
    only = tmp_path / "only.toml"
    only.write_text(path.read_text().replace(
        f'[{{ kind = "mesh", name = "good", path = "{good}" }}], ', ""))
    with pytest.raises(InputError, match="tear 'sunk' intersects the skin"):
        run_study(only, tmp_path / "none", face=face)
    assert not (tmp_path / "none").exists()


@contextlib.contextmanager
def _web_server():
    import http.server

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.BaseHTTPRequestHandler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        yield srv.server_address[1]
    finally:
        srv.shutdown()
        srv.server_close()


@contextlib.contextmanager
def _banner_server():
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen()
    sock.settimeout(20)

    def greet():
        try:
            conn, _ = sock.accept()
            with conn:
                conn.sendall(b"SSH-2.0-OpenSSH_9.2\r\n")
                time.sleep(1.0)
        except OSError:
            pass

    thread = threading.Thread(target=greet, daemon=True)
    thread.start()
    try:
        yield sock.getsockname()[1]
    finally:
        sock.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test05_bad_workers_and_addresses_are_refused_before_anything_is_written(tmp_path, capsys,
                                                                            variant):
    path = _study(tmp_path)
    out = tmp_path / "out"
    assert main(["study", str(path), "--out", str(out), "--workers", "0"]) == 2
    assert "--workers 0: expected at least 1 worker process" in capsys.readouterr().err
    addr = f"tcp://127.0.0.1:{_free_port()}"
    start = time.perf_counter()
    assert main(["study", str(path), "--out", str(out), "--scheduler", addr]) == 2
    assert time.perf_counter() - start < 30
    err = capsys.readouterr().err
    assert f"--scheduler {addr}: no Dask scheduler answered within 5 s" in err
    assert main(["study", str(path), "--out", str(out), "--scheduler", "localhost"]) == 2
    assert "expected a Dask scheduler address such as tcp://HOST:8786" in capsys.readouterr().err
    # Something that is not a Dask scheduler: a web server (waits for a request) and a server
    # that greets with a text banner (its bytes are no frame length): refused within seconds.
    for serve, says in ((_web_server, "sent no Dask handshake within 5 s"),
                        (_banner_server, "does not speak Dask's protocol")):
        with serve() as port:
            start = time.perf_counter()
            addr = f"tcp://127.0.0.1:{port}"
            assert main(["study", str(path), "--out", str(out), "--scheduler", addr]) == 2
            assert time.perf_counter() - start < 15
            assert f"--scheduler {addr}: the server there {says}" in capsys.readouterr().err
    assert main(["study", str(path), "--out", str(out), "--workers", "2", "--scheduler",
                 addr]) == 2
    assert "give one" in capsys.readouterr().err
    with pytest.raises(InputError, match="a face given in code cannot be sent to worker"):
        run_study(path, out, face=egg(2), workers=2)
    assert not out.exists()


def test06_dry_run_counts_and_writes_nothing(tmp_path, capsys, variant):
    path = _study(tmp_path)
    out = tmp_path / "out"
    plan = plan_study(path, out, workers=2)
    assert (plan["stimuli"], plan["images"], plan["pairs"], plan["tasks"]) == (4, 6, 4, 2)
    assert plan["images_to_render"] == 6 and plan["images_complete"] == 0
    assert plan["estimated_seconds"] > 0
    assert main(["study", str(path), "--out", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "4 stimuli, 6 distinct images in 4 pairs" in text and "estimated time" in text
    assert str(out / "manifest.json") in text and "nothing was rendered or written" in text
    assert not out.exists()


def test07_nan_samples_are_dropped_and_counted(tmp_path, variant):
    """A nested integrator whose samples are NaN in every other lane: primaryaov drops those
    samples (the pixel is the others' sum over spp, finite) and counts them."""
    import drjit as dr
    import mitsuba as mi

    from render.pair import render_loaded
    from render.scene import load_scene, primary_dict

    class Half(mi.SamplingIntegrator):
        def sample(self, scene, sampler, ray, medium=None, active=True):
            lane = dr.arange(mi.UInt32, dr.width(ray.o.x))
            bad = (lane & 1) == 1
            return dr.select(bad, mi.Spectrum(dr.nan), mi.Spectrum(1.0)), mi.Bool(True), []

        def aov_names(self):
            return []

    mi.register_integrator("fxtest_half", lambda props: Half(props))
    scene = load_scene({
        "type": "scene", "integrator": primary_dict({"type": "fxtest_half"}),
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8, "pixel_format": "rgba",
                                                   "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent"}},
        "ball": {"type": "sphere", "radius": 0.5, "center": [0, 0, 3]},
    })

    class Settings:  # what render_loaded reads of RenderSettings
        spp, seed, passes = 4, 0, (4,)

    img = render_loaded(scene, Settings, with_tear=False)
    assert np.all(np.isfinite(img.pixels))
    assert np.allclose(img.pixels[..., :3], 0.5)  # 2 of 4 samples kept, each 1
    assert img.dropped_samples == 8 * 8 * 2
