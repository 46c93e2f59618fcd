"""Stand-in faces and tears for render tests: small, fast, and shaped like the real ones, and
the few steps every render test takes (a stimulus for a face given in code, its frame, one
rendered image, a rendered pair read back)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import trimesh

from fxgen.face.model import Face
from fxgen.face.synthetic import egg  # noqa: F401  (the stand-in head)

#: Egg semi-axes (mm): the stand-in head.
EGG_AXES = np.array([72.0, 108.0, 90.0])


def stimulus(face: Face, name: str | None = None, **spec):
    """A resolved stimulus of ``face`` (given in code) with the stimulus-spec keys ``spec``."""
    from fxgen.spec import StimulusSpec, resolve

    return resolve(StimulusSpec(**spec), face_fingerprint=face.fingerprint(), name=name)


def preview(face: Face, out, views=("frontal", "three_quarter"), resolution=(64, 64), spp=4):
    """``fxgen preview`` of a face given in code: one stimulus per view, rendered to out."""
    from cli.jobs import preview as run

    stims = [stimulus(face, name=v, camera={"preset": v}, times=(1.0,),
                      render={"preset": "preview", "resolution": list(resolution), "spp": spp})
             for v in views]
    return run(stims, out, face=face)


def frame(stim, face, time=None):
    """The stimulus's geometry at ``time`` (default its first)."""
    from fxgen.frames import FrameSource

    return FrameSource.for_stimulus(stim, face).at(stim.times[0] if time is None else time)


def render_frame(stim, face, *, with_tear=True, wetness=None, seed=None):
    """One image of the stimulus at its first time: (raw RGBA, the loaded scene)."""
    from render.pair import Renderer, render_image
    from render.scene import load_scene

    fr = frame(stim, face)
    if wetness is not None:
        fr = replace(fr, wetness=np.full(len(fr.face.skin.vertices), wetness, np.float32))
    sc = load_scene(Renderer(stim, pairs=False).scene_dict(fr, with_tear=with_tear))
    settings = stim.settings if seed is None else stim.settings.model_copy(update={"seed": seed})
    return render_image(sc, settings)[0], sc


def egg_surface_point(x: float, y: float) -> np.ndarray:
    """The point of the (smooth) egg with the given x, y on its front (+z)."""
    a, b, c = EGG_AXES
    return np.array([x, y, c * np.sqrt(max(0.0, 1.0 - (x / a) ** 2 - (y / b) ** 2))])


def drop(center, radius: float = 4.0) -> trimesh.Trimesh:
    """A closed water drop: an icosphere."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    return trimesh.Trimesh(m.vertices + np.asarray(center, float), m.faces, process=False)


def drop_in_front(face: Face, x: float, y: float, radius: float = 4.0, gap: float = 0.3):
    """A drop just in front of the egg's skin at (x, y)."""
    p = egg_surface_point(x, y)
    n = p / EGG_AXES**2
    n /= np.linalg.norm(n)
    return drop(p + n * (radius + gap), radius)


def film(face: Face, center, radius: float, *, top: float = 0.1, bottom: float = 0.05):
    """A closed film shell over the skin within ``radius`` of ``center``: its top ``top`` mm
    above the skin, its bottom ``bottom`` mm inside it, side walls along the patch border."""
    skin = face.skin
    v = np.asarray(skin.vertices, float)
    n = np.asarray(skin.vertex_normals, float)
    cent = v[skin.faces].mean(axis=1)
    sel = np.linalg.norm(cent - np.asarray(center, float), axis=1) < radius
    pf = skin.faces[sel]
    used = np.unique(pf)
    remap = -np.ones(len(v), int)
    remap[used] = np.arange(len(used))
    pf = remap[pf]
    pv, pn = v[used], n[used]
    k = len(used)
    verts = np.vstack([pv + pn * top, pv - pn * bottom])
    faces = [pf, pf[:, ::-1] + k]
    edges = np.concatenate([pf[:, [0, 1]], pf[:, [1, 2]], pf[:, [2, 0]]])
    key = np.sort(edges, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    border = edges[counts[inv.ravel()] == 1]
    a, b = border[:, 0], border[:, 1]
    faces.append(np.stack([b, a, a + k], 1))
    faces.append(np.stack([b, a + k, b + k], 1))
    mesh = trimesh.Trimesh(verts, np.vstack(faces), process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    return mesh


def write_mesh(mesh: trimesh.Trimesh, path) -> str:
    mesh.export(str(path))
    return str(path)


CLOSE_CAMERA = {"preset": "frontal", "origin": [0.0, 0.0, 400.0], "target": [0.0, 0.0, 90.0],
                "fov_deg": 15.0}


def pair_files(result, k: int = 0):
    """The EXR and PNG paths of pair ``k`` of a :class:`cli.jobs.StimulusResult`:
    ((with exr, with png), (without exr, without png))."""
    rows = {r["image_id"]: r for r in result.images}
    folder = result.manifest.parent
    p = result.pairs[k]
    return tuple((folder / rows[p[key]]["exr"], folder / rows[p[key]]["png"])
                 for key in ("with_image", "without_image"))


def read_pair(result, k: int = 0):
    """Pair ``k``'s two EXRs: (RGBA with tear, RGBA without, channels with, channels
    without, header with, header without)."""
    from outputs import images

    (w_exr, _), (o_exr, _) = pair_files(result, k)
    w, hw = images.read_exr(w_exr)
    o, ho = images.read_exr(o_exr)
    return (np.stack([w[c] for c in "RGBA"], -1), np.stack([o[c] for c in "RGBA"], -1), w, o, hw, ho)


def two_drop_study(tmp_path, face: Face, *, name: str = "tiny",
                   description: str = "two drops on an egg", times: str = "[0.0]",
                   extra: str = "", filename: str = "study.toml") -> Path:
    """A study file on the egg ``face``: two stimuli, each one drop mesh (tear ``drop``) in
    front of it, seen by :data:`CLOSE_CAMERA` at 32 x 32 pixels, 4 spp, at ``times`` (TOML);
    ``extra`` TOML is appended (a ``[design]``, ``[[vary]]`` tables)."""
    import json

    a = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "a.ply")
    b = write_mesh(drop_in_front(face, -12.0, -4.0, radius=3.0), tmp_path / "b.ply")
    cam = ", ".join(f"{k} = {json.dumps(v)}" for k, v in CLOSE_CAMERA.items())
    path = Path(tmp_path) / filename
    path.write_text(f"""
name = "{name}"
description = "{description}"
[base]
camera = {{ {cam} }}
render = {{ resolution = [32, 32], spp = 4 }}
[factors]
tears = [ [{{ kind = "mesh", name = "drop", path = "{a}" }}], [{{ kind = "mesh", name = "drop", path = "{b}" }}] ]
times = {times}
{extra}""")
    return path
