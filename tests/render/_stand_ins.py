"""Stand-in faces and tears for render tests: small, fast, and shaped like the real ones."""

from __future__ import annotations

import numpy as np
import trimesh

from fxgen.face.model import Face

#: Egg semi-axes (mm): the stand-in head.
EGG_AXES = np.array([72.0, 108.0, 90.0])


def egg(subdivisions: int = 5, tone: float = 0.3) -> Face:
    """An ellipsoid skin, 144 x 216 x 180 mm, no parts."""
    sph = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    skin = trimesh.Trimesh(sph.vertices * EGG_AXES, sph.faces, process=False)
    return Face(skin, {"nose_tip": [0.0, 0.0, 90.0]}, skin_tone=tone, source="egg")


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


def read_pair(pair):
    """A rendered pair's two EXRs: (RGBA with tear, RGBA without, channels with, channels
    without, header with, header without)."""
    from render import imageio

    w, hw = imageio.read_exr(pair.with_tear.exr)
    o, ho = imageio.read_exr(pair.without_tear.exr)
    return (np.stack([w[c] for c in "RGBA"], -1), np.stack([o[c] for c in "RGBA"], -1), w, o, hw, ho)
