"""A stimulus image's scene for Blender's Cycles, and renders of it there (benchmarks only).

Why. ``fxgen bench noise`` compares fxgen's noise per second with Cycles', the renderer a lab
would otherwise use, on the same scene: the same meshes (positions, normals, texture
coordinates and per-vertex attributes), the same hair curves, camera, lights and materials.

How. :func:`cycles_scene` turns what fxgen renders (the renderer's shape and hair records, the
sensor and the light rig as :mod:`render.scene` builds them for Mitsuba) into a plain
description: ``scene.json`` (camera, film, lights, world, integrator, every object with its
material as the Mitsuba BSDF dict it is rendered with) and ``arrays.npz`` (the geometry and
textures). :mod:`render.cycles_blender` (run by a Python that has Blender's ``bpy`` 4.5, which
is not fxgen's: ``bpy`` pins numpy 1.26, fxgen's libraries need numpy 2) builds the Cycles
scene from it, translating each BSDF dict to a node tree, and renders it.

The conversions, each the same light transport as Mitsuba's:

- Camera: Mitsuba looks along +z with +x to the image's left; Blender's camera along -z with
  +x to the right: the columns of the camera matrix are ``(-x, y, -z, origin)``. The field of
  view is along the smaller image side (``fov_axis = "smaller"``).
- Rectangle lights: Mitsuba's ``rectangle`` is [-1, 1]^2 scaled by its matrix and emits
  along +z; a Blender area light emits along -z. Cycles' area light of power ``P`` watts and
  area ``A`` has radiance ``P / (pi A)``, so ``P = pi A L`` for Mitsuba's radiance ``L``
  (the largest channel; the colour is ``L / max L``).
- The environment: a constant radiance is the world colour at strength 1. An environment
  map's direction ``d`` (Mitsuba: ``u = atan2(d.x, -d.z) / 2 pi``, ``v`` from +y) is
  Blender's equirectangular lookup of ``(d.z, d.x, d.y)``.
- ``hide_emitters``: the world and lights are not seen by camera rays (a transparent film,
  the lights invisible to the camera).
- ``max_depth`` n (Mitsuba counts path vertices) is n - 1 bounces in Cycles.
- ``tearpath``'s see-through shadow rays: a surface whose BSDF transmits specularly (water,
  the cornea) is, for shadow rays only, a transparent surface of colour ``1 - F`` (Fresnel
  at the water IOR), as the integrator weighs them.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from fxgen.errors import InputError

#: The Blender release the Cycles side is written and measured against.
BPY_VERSION = "4.5"
#: Environment variable naming a Python interpreter that can ``import bpy``.
PYTHON_ENV = "FXGEN_CYCLES_PYTHON"
#: Mitsuba BSDF plugins the Cycles side translates.
BSDF_TYPES = ("principled", "blendbsdf", "dielectric", "roughdielectric", "thindielectric",
              "diffuse", "normalmap", "null", "hair")
#: Texture plugins it translates.
TEXTURE_TYPES = ("mesh_attribute", "bitmap", "rgb")


def _matrix(transform) -> np.ndarray:
    m = np.array(transform.matrix, dtype=np.float64).reshape(4, 4)
    if not np.all(np.isfinite(m)):
        raise ValueError("a transform has non-finite entries")
    return m


def camera_matrix(to_world: np.ndarray) -> np.ndarray:
    """Blender's camera matrix for Mitsuba's sensor ``to_world`` (see the module text)."""
    m = np.array(to_world, dtype=np.float64).copy()
    m[:3, 0] *= -1.0
    m[:3, 2] *= -1.0
    return m


def area_light(to_world: np.ndarray, radiance) -> dict:
    """A Blender area light for Mitsuba's ``rectangle`` of matrix ``to_world`` and radiance
    ``radiance``: unit-axis matrix emitting along its -z, full sizes, colour and watts."""
    m = np.asarray(to_world, dtype=np.float64)
    ax, ay = m[:3, 0], m[:3, 1]
    sx, sy = 2.0 * np.linalg.norm(ax), 2.0 * np.linalg.norm(ay)
    # Mitsuba's rectangle normal: the matrix's normal transform of +z (its inverse transpose)
    n = np.linalg.inv(m[:3, :3]).T @ np.array([0.0, 0.0, 1.0])
    n /= np.linalg.norm(n)
    x = ax / np.linalg.norm(ax)
    z = -n
    x = x - z * np.dot(x, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = x, y, z, m[:3, 3]
    L = np.asarray(radiance, dtype=np.float64).reshape(3)
    peak = float(L.max())
    area = sx * sy * abs(float(np.dot(np.cross(ax / np.linalg.norm(ax), ay / np.linalg.norm(ay)),
                                            n)))
    return {"matrix": out.tolist(), "size": [float(sx), float(sy)],
            "color": (L / peak).tolist() if peak > 0 else [0.0, 0.0, 0.0],
            "energy_w": math.pi * area * peak}


def melanin(eumelanin: float, pheomelanin: float) -> tuple[float, float]:
    """Cycles' Principled Hair (melanin) ``(melanin, redness)`` for Mitsuba's ``hair``
    concentrations: Cycles takes ``q = -ln(1 - melanin)`` as the total and splits it by the
    redness, ``eumelanin = q (1 - redness)``, ``pheomelanin = q redness``."""
    q = float(eumelanin) + float(pheomelanin)
    if q <= 0.0:
        return 0.0, 0.0
    return 1.0 - math.exp(-q), float(pheomelanin) / q


def principled_ior(specular: float) -> float:
    """The IOR whose normal-incidence reflectance is Mitsuba's principled ``specular``
    (``F0 = 0.08 specular``), for Blender's Principled BSDF (Specular IOR Level 0.5)."""
    f0 = min(max(0.08 * float(specular), 0.0), 0.999)
    s = math.sqrt(f0)
    return (1.0 + s) / (1.0 - s)


def bspline_keys(control_points: np.ndarray, counts: np.ndarray, per_segment: int = 2
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Points on fxgen's uniform cubic B-spline strands (``control_points`` (n, 4): x, y, z,
    radius; ``counts`` control points per strand), ``per_segment`` per segment plus the end,
    for Cycles' Catmull-Rom curves through them: ``(points (m, 4), keys per strand)``."""
    cp = np.asarray(control_points, dtype=np.float64)
    counts = np.asarray(counts, dtype=np.int64)
    t = np.arange(per_segment, dtype=np.float64) / per_segment
    basis = np.stack([(1 - t) ** 3, 3 * t ** 3 - 6 * t ** 2 + 4, -3 * t ** 3 + 3 * t ** 2 + 3 * t + 1,
                      t ** 3], axis=1) / 6.0
    end = np.array([0.0, 1.0, 4.0, 1.0]) / 6.0
    pts, keys, start = [], [], 0
    for c in counts:
        p = cp[start:start + c]
        start += c
        segs = c - 3
        if segs < 1:
            raise ValueError(f"a hair strand has {c} control points; a cubic B-spline needs 4")
        windows = np.stack([p[i:i + 4] for i in range(segs)])  # (segs, 4, 4)
        pts.append(np.einsum("tk,skd->std", basis, windows).reshape(-1, 4))
        pts.append((end @ p[-4:])[None])
        keys.append(segs * per_segment + 1)
    return np.concatenate(pts), np.asarray(keys, dtype=np.int64)


class _Arrays:
    def __init__(self):
        self.arrays: dict[str, np.ndarray] = {}

    def add(self, name: str, value, dtype=np.float32) -> str:
        a = np.ascontiguousarray(value, dtype=dtype)
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: non-finite values")
        key = f"a{len(self.arrays)}_{name}"
        self.arrays[key] = a
        return key


def _plain(d, arrays: _Arrays, where: str):
    """A BSDF/texture/medium dict with arrays moved to ``arrays`` (``{"array": key}``) and
    every plugin type checked to be one the Cycles side translates."""
    if isinstance(d, dict):
        kind = d.get("type")
        known = BSDF_TYPES + TEXTURE_TYPES + ("homogeneous", "isotropic")
        if kind is not None and kind not in known:
            raise InputError(f"{where}: the Cycles export does not translate Mitsuba's "
                             f"{kind!r}; it knows {', '.join(known)}")
        out = {k: _plain(v, arrays, f"{where}.{k}") for k, v in d.items()}
        # Cycles' own parameters for what its nodes take differently (see the module text)
        if kind == "principled":
            out["cycles_ior"] = principled_ior(d.get("specular", 0.5))
        elif kind == "hair":
            out["cycles_melanin"], out["cycles_melanin_redness"] = melanin(
                d.get("eumelanin", 1.3), d.get("pheomelanin", 0.2))
        return out
    if isinstance(d, np.ndarray):
        return {"array": arrays.add(where.rsplit(".", 1)[-1], d)}
    if isinstance(d, (list, tuple)):
        return [float(x) for x in d]
    if isinstance(d, (np.floating, np.integer)):
        return d.item()
    if isinstance(d, (str, bool, int, float)) or d is None:
        return d
    raise InputError(f"{where}: the Cycles export cannot write a {type(d).__name__}")


def _see_through(bsdf: dict) -> bool:
    """Whether ``tearpath``'s shadow rays pass through a surface of this BSDF (its flags have
    delta transmission: a smooth dielectric anywhere in a blend)."""
    kind = bsdf.get("type")
    if kind in ("dielectric", "thindielectric"):
        return True
    if kind == "blendbsdf":
        return _see_through(bsdf["bsdf_0"]) or _see_through(bsdf["bsdf_1"])
    if kind == "normalmap":
        return _see_through(bsdf["bsdf"])
    return False


def cycles_scene(renderer, frame, *, with_tear: bool = True) -> tuple[dict, dict[str, np.ndarray]]:
    """The description of one image of ``renderer``'s stimulus at ``frame`` for
    :mod:`render.cycles_blender`: ``(scene, arrays)`` (see the module text)."""
    from fxgen.constants import WATER_IOR
    from render.scene import light_dicts, sensor_dict

    stim, settings = renderer.stim, renderer.settings
    if settings.rfilter != "box":
        raise InputError(f"{stim.source}: key 'render.rfilter': the Cycles export takes the box "
                         f"filter, got {settings.rfilter!r}")
    sensor = sensor_dict(stim.camera, settings)
    width, height = sensor["film"]["width"], sensor["film"]["height"]
    arrays = _Arrays()
    scene: dict = {
        "blender": BPY_VERSION,
        "film": {"width": int(width), "height": int(height), "transparent": True},
        "camera": {"matrix": camera_matrix(_matrix(sensor["to_world"])).tolist(),
                   "fov_deg": float(sensor["fov"]),
                   "sensor_fit": "HORIZONTAL" if width <= height else "VERTICAL",
                   "clip": [float(sensor["near_clip"]), float(sensor["far_clip"])]},
        "integrator": {"max_bounces": int(settings.max_depth) - 1,
                       "see_through_shadows": renderer.integrator == "tearpath",
                       "shadow_ior": float(WATER_IOR)},
        "lights": [], "world": None, "meshes": [], "curves": [],
    }
    for key, d in light_dicts(stim.lights).items():
        if d["type"] == "rectangle":
            radiance = d["emitter"]["radiance"]["value"]
            scene["lights"].append({"name": key, **area_light(_matrix(d["to_world"]), radiance)})
        elif d["type"] == "constant":
            scene["world"] = {"type": "constant", "color": [float(v) for v in d["radiance"]["value"]]}
        elif d["type"] == "envmap":
            scene["world"] = {"type": "envmap", "filename": str(Path(d["filename"]).resolve()),
                              "scale": float(d.get("scale", 1.0))}
        else:
            raise InputError(f"{stim.source}: the Cycles export does not translate the emitter "
                             f"{d['type']!r}")
    for s in renderer.shape_specs(frame, with_tear=with_tear):
        m = {"name": s.key,
             "vertices": arrays.add(s.key + "_v", s.vertices),
             "faces": arrays.add(s.key + "_f", s.faces, np.int32),
             "normals": None if s.normals is None else arrays.add(s.key + "_n", s.normals),
             "uv": None if s.uv is None else arrays.add(s.key + "_uv", s.uv),
             "attributes": {k: arrays.add(k, v) for k, v in (s.attributes or {}).items()},
             "bsdf": _plain(s.bsdf, arrays, f"{s.key}.bsdf"),
             "interior": None if s.interior is None else _plain(s.interior, arrays,
                                                                 f"{s.key}.interior"),
             "see_through": _see_through(s.bsdf)}
        scene["meshes"].append(m)
    for h in renderer.hair_specs(frame, with_tear=with_tear):
        pts, keys = bspline_keys(h.control_points, h.counts)
        scene["curves"].append({"name": h.key, "points": arrays.add(h.key + "_p", pts),
                                "keys": arrays.add(h.key + "_k", keys, np.int32),
                                "bsdf": _plain(h.bsdf, arrays, f"{h.key}.bsdf")})
    return scene, arrays.arrays


def write_cycles_scene(out_dir: Path, renderer, frame, *, with_tear: bool = True) -> Path:
    """``scene.json`` and ``arrays.npz`` of :func:`cycles_scene` in ``out_dir`` (returned)."""
    scene, arrays = cycles_scene(renderer, frame, with_tear=with_tear)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez(out_dir / "arrays.npz", **arrays)
    (out_dir / "scene.json").write_text(json.dumps(scene, indent=1) + "\n")
    return out_dir


def find_python(explicit: str | None = None) -> tuple[str | None, str]:
    """A Python that imports ``bpy`` (``explicit``, else ``$FXGEN_CYCLES_PYTHON``, else this
    one), and why none was found: ``(path or None, message)``."""
    candidates = [c for c in (explicit, os.environ.get(PYTHON_ENV)) if c] or [sys.executable]
    tried = []
    for c in candidates:
        exe = shutil.which(c) or (c if Path(c).exists() else None)
        if exe is None:
            tried.append(f"{c} (not found)")
            continue
        r = subprocess.run([exe, "-c", "import bpy; print(bpy.app.version_string)"],
                           capture_output=True, text=True, check=False)
        version = r.stdout.strip().splitlines()[-1] if r.returncode == 0 and r.stdout.strip() else ""
        if version.startswith(BPY_VERSION):
            return exe, f"Blender {version} ({exe})"
        tried.append(f"{c} ({'bpy ' + version if version else 'no bpy'})")
    return None, (f"no Python with Blender's bpy {BPY_VERSION} (tried {', '.join(tried)}); "
                  f"make one with `python -m venv .venv-cycles && .venv-cycles/bin/pip install "
                  f"'bpy=={BPY_VERSION}.*'` and set {PYTHON_ENV}=.venv-cycles/bin/python")


def render_cycles(python: str, scene_dir: Path, jobs: list[dict], *, threads: int = 2,
                  timeout: float | None = None) -> list[dict]:
    """Render ``scene_dir`` in Cycles once per job (``{"spp", "seed", "out"}``: an EXR path),
    in one Blender process (the scene built once, its BVH kept between renders), by
    :mod:`render.cycles_blender`. Returns the jobs with ``seconds`` (the render's wall time)."""
    script = Path(__file__).with_name("cycles_blender.py")
    spec = Path(scene_dir) / "jobs.json"
    spec.write_text(json.dumps({"threads": int(threads), "jobs": jobs}))
    r = subprocess.run([python, str(script), str(scene_dir), str(spec)], capture_output=True,
                       text=True, timeout=timeout, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"Cycles render of {scene_dir} failed ({r.returncode}):\n"
                           f"{r.stderr[-4000:]}{r.stdout[-2000:]}")
    return json.loads((Path(scene_dir) / "times.json").read_text())

