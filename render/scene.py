"""Pure builders from presets to Mitsuba scene dicts (the ``mi.load_dict`` convention).

Only :func:`face_shapes` touches geometry (through :mod:`render.mesh_adapter`); the rest are
plain dicts that can be checked without rendering. Transforms need a Mitsuba variant set.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fxgen.errors import InputError
from render import materials
from render.presets import CameraPreset, LightRig, RenderSettings


def _look_at(origin, target, up):
    import mitsuba as mi

    return mi.ScalarTransform4f().look_at(
        origin=[float(v) for v in origin], target=[float(v) for v in target], up=[float(v) for v in up]
    )


def sensor_dict(camera: CameraPreset, settings: RenderSettings) -> dict:
    """A perspective sensor with an RGBA ``hdrfilm`` and the settings' sampler and filter."""
    width, height = settings.resolution
    return {
        "type": "perspective",
        "fov": float(camera.fov_deg),
        "fov_axis": "smaller",
        "near_clip": 10.0,
        "far_clip": 10000.0,
        "to_world": _look_at(camera.origin, camera.target, camera.up),
        "sampler": {"type": settings.sampler, "sample_count": settings.spp, "seed": settings.seed},
        "film": {
            "type": "hdrfilm",
            "width": int(width),
            "height": int(height),
            "pixel_format": "rgba",
            "rfilter": {"type": settings.rfilter},
        },
    }


def integrator_dict(settings: RenderSettings) -> dict:
    """The integrator: ``path`` (or ``volpath`` for subsurface skin)."""
    return {"type": settings.integrator, "max_depth": int(settings.max_depth), "hide_emitters": True}


def light_dicts(rig: LightRig, *, base_dir: Path | None = None) -> dict[str, dict]:
    """Emitters of a rig: rectangles facing their targets, and the environment."""
    import mitsuba as mi

    out: dict[str, dict] = {}
    for light in rig.lights:
        sx, sy = light.size_mm
        to_world = _look_at(light.position, light.target, _up_for(light.position, light.target))
        out[f"light_{light.name}"] = {
            "type": "rectangle",
            "to_world": to_world @ mi.ScalarTransform4f().scale([sx / 2.0, sy / 2.0, 1.0]),
            "emitter": {"type": "area", "radiance": materials.rgb(light.radiance)},
        }
    env = rig.environment
    if env is not None and env.kind == "constant":
        out["environment"] = {"type": "constant", "radiance": materials.rgb(env.radiance)}
    elif env is not None and env.kind == "envmap":
        path = Path(env.filename or "")
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
        if not path.is_file():
            raise InputError(f"environment map file {path} does not exist")
        out["environment"] = {"type": "envmap", "filename": str(path), "scale": env.scale}
    return out


def _up_for(position, target) -> tuple[float, float, float]:
    d = np.asarray(target, float) - np.asarray(position, float)
    return (0.0, 0.0, 1.0) if abs(d[1]) > 0.99 * np.linalg.norm(d) else (0.0, 1.0, 0.0)


def face_shapes(face, *, tears=(), wetness=None) -> dict:
    """Mitsuba meshes for a face's skin, parts and tears.

    Keys are ``skin``, ``part_<name>`` and ``tear_<name>`` (dots become underscores: Mitsuba
    reserves them). ``tears`` is a sequence of ``(name, trimesh.Trimesh)`` closed water shells;
    ``wetness`` an optional (n_skin,) array in [0, 1] that darkens and glosses the skin.
    """
    from render.mesh_adapter import to_mitsuba

    skin = face.skin
    if wetness is None:
        skin_bsdf, attributes = materials.skin_bsdf(face.skin_tone), None
    else:
        skin_bsdf = materials.wet_skin_bsdf(face.skin_tone)
        attributes = {"vertex_wetness": np.clip(wetness, 0.0, 1.0)}
    shapes = {
        "skin": to_mitsuba(
            "skin", skin.vertices, skin.faces, skin_bsdf,
            normals=skin.vertex_normals, attributes=attributes,
        )
    }
    for name, mesh in tears:
        shapes["tear_" + name.replace(".", "_")] = to_mitsuba(
            f"tear_{name}", mesh.vertices, mesh.faces, materials.water_bsdf(),
            normals=mesh.vertex_normals,
        )
    for name, part in face.parts.items():
        mesh = part.mesh
        shapes["part_" + name.replace(".", "_")] = to_mitsuba(
            name, mesh.vertices, mesh.faces, materials.part_bsdf(part.material),
            normals=mesh.vertex_normals,
        )
    return shapes


def scene_dict(
    camera: CameraPreset, rig: LightRig, settings: RenderSettings, shapes: dict
) -> dict:
    """The whole scene dict: integrator, sensor, emitters and the given shapes."""
    scene = {
        "type": "scene",
        "integrator": integrator_dict(settings),
        "sensor": sensor_dict(camera, settings),
    }
    scene.update(light_dicts(rig))
    scene.update(shapes)
    return scene


def load_scene(scene: dict):
    """``mi.load_dict`` with the order of emitters and shapes as declared, every time.

    With its default ``optimize=True`` (merging identical objects), Mitsuba 3.9.1 puts the
    emitters in an order that changes from one load to the next; emitter sampling then maps the
    same random numbers to other lights, and the same spec and seed give different noise.
    ``optimize=False`` keeps the declared order, so equal specs render to equal pixels.
    """
    import mitsuba as mi

    return mi.load_dict(scene, optimize=False)
