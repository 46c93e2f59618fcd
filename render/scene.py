"""Pure builders from presets to Mitsuba scene dicts (the ``mi.load_dict`` convention).

:func:`shape_specs` turns a face, its tears and the skin's wetness into plain mesh records;
:func:`render_specs` splits the skin of those for rendering (:mod:`render.split`);
:func:`build_shapes` makes Mitsuba meshes of them (through :mod:`render.mesh_adapter`); the
rest are plain dicts that can be checked without rendering. Transforms need a Mitsuba variant
set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fxgen.spec.scene import CameraPreset, LightRig, RenderSettings
from render import materials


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
        # The sampler is made for the largest render pass (all of the spp where one pass holds
        # it): one made for 262144 spp and rendered in passes of 1024 died with signal 11 in
        # Mitsuba 3.9.1 at the 22nd pass.
        "sampler": {"type": settings.sampler, "sample_count": int(settings.passes[0]),
                    "seed": settings.seed},
        "film": {
            "type": "hdrfilm",
            "width": int(width),
            "height": int(height),
            "pixel_format": "rgba",
            "rfilter": {"type": settings.rfilter},
        },
    }


def integrator_dict(settings: RenderSettings) -> dict:
    """The integrator: ``path``, ``tearpath`` (``path`` in a scalar variant) or ``volpath``
    (subsurface skin)."""
    from render.integrator import resolve_integrator

    out = {"type": resolve_integrator(settings.integrator), "max_depth": int(settings.max_depth),
           "hide_emitters": True}
    if getattr(settings, "rr_depth", 5) != 5:  # Mitsuba's default otherwise
        out["rr_depth"] = int(settings.rr_depth)
    if out["type"] == "tearpath" and getattr(settings, "emitter_sampling", "uniform") == "local":
        out["emitter_selection"] = "local"
    if out["type"] == "tearpath" and not getattr(settings, "mirror_light", True):
        out["mirror_light"] = False
    return out


def moment_dict(nested: dict) -> dict:
    """``nested`` (an integrator dict) wrapped in ``rgbmoment``
    (:func:`render.integrator._moment_class`): the same image, plus the per-pixel first and
    second moments of its RGB samples as AOVs (:data:`render.integrator.MOMENT_AOVS`)."""
    from render.integrator import MOMENT_NAME

    return {"type": MOMENT_NAME, "nested": nested}


#: The least share of next-event samples any emitter gets under ``emitter_sampling =
#: "contribution"`` (of an even split): an estimate that is too low never starves a light.
MIN_EMITTER_SHARE = 0.25


def _luminance(rgb) -> float:
    r, g, b = (float(c) for c in rgb)
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def _envmap_mean(filename: str) -> float:
    import mitsuba as mi

    return float(np.mean(np.asarray(mi.Bitmap(str(filename)).convert(
        mi.Bitmap.PixelFormat.Y, mi.Struct.Type.Float32, srgb_gamma=False))))


def emitter_weights(rig: LightRig, at, facing=None) -> dict[str, float]:
    """Each emitter's next-event sampling weight (Mitsuba's ``sampling_weight``) under
    ``emitter_sampling = "contribution"``: an estimate of the irradiance it gives at the point
    ``at`` (the camera's target, mm) on a surface that faces ``facing`` (the direction to the
    camera; None: each light), with nothing in the way.

    A rectangle of luminance ``L`` and area ``A``, at distance ``d``, whose normal makes the
    angle ``theta`` with the direction to ``at``: ``L A cos(theta) cos(phi) / d^2`` (the
    small-source limit of its solid angle), ``phi`` the angle between ``facing`` and the
    direction to the light (a light behind the face, a rim light, lights what the camera does
    not see); the environment: ``pi L`` (a hemisphere of it; an environment map's mean
    luminance times its scale). Each weight is at least :data:`MIN_EMITTER_SHARE` of the
    mean, so every light keeps samples. Only the lights and the camera enter, never the
    scene's shapes: the two images of a pair get the same weights, hence the same decisions
    from the same random numbers.
    """
    at = np.asarray(at, float)
    if facing is not None:
        facing = np.asarray(facing, float) / np.linalg.norm(facing)
    raw: dict[str, float] = {}
    for light in rig.lights:
        pos, tgt = np.asarray(light.position, float), np.asarray(light.target, float)
        to = at - pos
        d2 = float(to @ to)
        normal = (tgt - pos) / np.linalg.norm(tgt - pos)
        cos = max(float(normal @ to) / np.sqrt(d2), 0.0) if d2 > 0 else 1.0
        if facing is not None and d2 > 0:
            cos *= max(float(facing @ -to) / np.sqrt(d2), 0.0)
        area = float(light.size_mm[0]) * float(light.size_mm[1])
        raw[f"light_{light.name}"] = _luminance(light.radiance) * area * cos / max(d2, 1e-9)
    env = rig.environment
    if env is not None and env.kind == "constant":
        raw["environment"] = np.pi * _luminance(env.radiance)
    elif env is not None and env.kind == "envmap":
        try:
            raw["environment"] = np.pi * float(env.scale) * _envmap_mean(env.filename)
        except RuntimeError:  # not readable here (a path not resolved yet): an even share
            raw["environment"] = None
    if raw.get("environment", 0.0) is None:
        others = [v for k, v in raw.items() if k != "environment"]
        raw["environment"] = sum(others) / len(others) if others else 1.0
    if not raw:
        return {}
    mean = sum(raw.values()) / len(raw)
    if mean <= 0.0:
        return dict.fromkeys(raw, 1.0)
    return {k: float(max(v, MIN_EMITTER_SHARE * mean) / mean) for k, v in raw.items()}


def light_dicts(rig: LightRig, weights: dict[str, float] | None = None) -> dict[str, dict]:
    """Emitters of a rig: rectangles facing their targets, and the environment (an environment
    map's file as the resolved stimulus names it: absolute, checked to be an HDR image).
    ``weights`` (:func:`emitter_weights`): each emitter's ``sampling_weight``; None: Mitsuba's
    default, 1 for every emitter."""
    import mitsuba as mi

    def weighted(key: str, emitter: dict) -> dict:
        if weights is not None and key in weights:
            emitter = {**emitter, "sampling_weight": float(weights[key])}
        return emitter

    out: dict[str, dict] = {}
    for light in rig.lights:
        sx, sy = light.size_mm
        to_world = _look_at(light.position, light.target, _up_for(light.position, light.target))
        key = f"light_{light.name}"
        out[key] = {
            "type": "rectangle",
            "to_world": to_world @ mi.ScalarTransform4f().scale([sx / 2.0, sy / 2.0, 1.0]),
            "emitter": weighted(key, {"type": "area", "radiance": materials.rgb(light.radiance)}),
        }
    env = rig.environment
    if env is not None and env.kind == "constant":
        out["environment"] = weighted("environment", {
            "type": "constant", "radiance": materials.rgb(env.radiance)})
    elif env is not None and env.kind == "envmap":
        out["environment"] = weighted("environment", {
            "type": "envmap", "filename": str(env.filename), "scale": env.scale})
    return out


def _up_for(position, target) -> tuple[float, float, float]:
    d = np.asarray(target, float) - np.asarray(position, float)
    return (0.0, 0.0, 1.0) if abs(d[1]) > 0.99 * np.linalg.norm(d) else (0.0, 1.0, 0.0)


@dataclass(frozen=True, eq=False)
class ShapeSpec:
    """One mesh of a scene, as plain data: what :func:`shape_specs` makes and export writes.

    Attributes
    ----------
    key : str
        The scene dict key (and Mitsuba shape id): ``skin``, ``part_<name>``, ``tear_<name>``.
    name : str
        The mesh name.
    vertices : (n, 3) float
    faces : (m, 3) int
    normals : (n, 3) float or None
    bsdf : dict
    attributes : dict[str, (n,) float] or None
    interior : dict or None
        A medium inside the closed mesh (subsurface skin, absorbing tear water).
    uv : (n, 2) float or None
        Texture coordinates (the scan-based head's eye shells, for their bitmap textures).
    """

    key: str
    name: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None
    bsdf: dict
    attributes: dict | None = None
    interior: dict | None = None
    uv: np.ndarray | None = None


def tear_key(name: str) -> str:
    """The scene key of a tear called ``name``."""
    return "tear_" + name.replace(".", "_")


def meniscus_key(name: str) -> str:
    """The scene key of the face's own lid meniscus ``name`` (not a tear: no ``tear_``)."""
    return "face_" + name.replace(".", "_")


def shape_specs(face, *, tears=(), wetness=None, skin_model: str = "principled",
                wet: bool | None = None, tear_absorption=None,
                skin_relief: float | None = None, menisci=()) -> list[ShapeSpec]:
    """The meshes of a face's skin, tears, lid menisci and parts, in scene order (skin,
    tears, menisci, parts). ``menisci``: the face's own lower-lid tear menisci, (name, mesh),
    water as the tears are, but part of the face (not in the tear mask).

    ``wet`` (default: whether ``wetness`` is given) selects the wet-skin BSDF, weighted by the
    per-vertex ``wetness`` (zeros where it is None). A pair's two images both use the wet-skin
    BSDF, the dry one with zero wetness, so that the skin's code path is the same in both.

    The skin's fine relief (pores and fine lines, :mod:`fxgen.face.relief`) wraps whatever
    skin BSDF that gives, at strength ``skin_relief`` (default: the face's own,
    ``face.params["skin_relief"]``: 1 for the scan-based head, none for other faces); the skin
    then carries texture coordinates. The scan-based head's redness
    (``face.params["redness"]``) tints its albedo, and its caruncles get a moist film.
    """
    from fxgen.face.appearance import (
        brow_density,
        caruncle_density,
        complexion_densities,
        lip_density,
        mucosa_density,
        redness_amounts,
        redness_densities,
        relief_density,
    )
    from fxgen.face.relief import skin_relief_strength

    skin = face.skin
    wet = (wetness is not None) if wet is None else bool(wet)
    brow, lip = brow_density(face), lip_density(face)
    complexion, mucosa = complexion_densities(face), mucosa_density(face)
    caruncle = caruncle_density(face)
    amounts = redness_amounts(face)
    redness = (materials.redness_factor(redness_densities(face), amounts)
               if any(a > 0.0 for a in amounts.values()) else None)
    from fxgen.face.hair import hair_groups, scalp_vertex_density

    if "scalp" in hair_groups(face):  # the skin under short hair is not seen pale
        complexion = {**(complexion or {}), "scalp": scalp_vertex_density(face)}
    plain = (brow is None and lip is None and complexion is None and mucosa is None
             and caruncle is None and redness is None)
    albedo_attr = None if plain else materials.ALBEDO_ATTRIBUTE
    skin_bsdf, skin_interior = materials.skin_material(
        face.skin_tone, skin_model, wet=wet, albedo_attribute=albedo_attr
    )
    attributes = {}
    if albedo_attr is not None:
        attributes[albedo_attr] = materials.skin_albedo_map(
            face.skin_tone, brow, lip, complexion=complexion, mucosa=mucosa, redness=redness,
            caruncle=caruncle)
    if wet:
        w = np.zeros(len(skin.vertices), np.float32) if wetness is None else wetness
        attributes["vertex_wetness"] = np.clip(np.asarray(w, np.float32), 0.0, 1.0)
        from render.submersion import (
            submerged_weight,  # skin in a water shell meets water
        )

        attributes[materials.SUBMERGED_ATTRIBUTE] = submerged_weight(skin.vertices, tears)
        if albedo_attr is not None and skin_model == "principled":
            attributes[albedo_attr + materials.IMMERSED_SUFFIX] = \
                materials.immersed_skin_albedo(attributes[albedo_attr])
    strength = skin_relief_strength(face) if skin_relief is None else float(skin_relief)
    skin_uv = None
    if strength > 0.0:
        from fxgen.face.relief import (
            face_relief_seed,
            relief_normal_map,
            skin_normal_map,
        )
        from fxgen.face.relief import skin_uv as uv_of

        normal_map = (skin_normal_map(face) if skin_relief is None
                      else relief_normal_map(face_relief_seed(face.rest_face), strength))
        skin_bsdf = materials.skin_relief_bsdf(skin_bsdf, normal_map)
        attributes[materials.RELIEF_ATTRIBUTE] = np.asarray(relief_density(face), np.float32)
        skin_uv = uv_of(face)
    if caruncle is not None and skin_model == "principled":
        skin_bsdf = materials.moist_caruncle_bsdf(skin_bsdf)
        attributes[materials.CARUNCLE_ATTRIBUTE] = np.asarray(caruncle, np.float32)
    attributes = attributes or None
    out = [ShapeSpec("skin", "skin", skin.vertices, skin.faces, skin.vertex_normals,
                     skin_bsdf, attributes, skin_interior, uv=skin_uv)]
    water_interior = None if tear_absorption is None else materials.water_medium(tear_absorption)
    for name, mesh in tears:
        out.append(ShapeSpec(tear_key(name), f"tear_{name}", mesh.vertices, mesh.faces,
                             mesh.vertex_normals, materials.water_bsdf(), None, water_interior))
    for name, mesh in menisci:
        out.append(ShapeSpec(meniscus_key(name), name, mesh.vertices, mesh.faces,
                             mesh.vertex_normals, materials.water_bsdf(), None, water_interior))
    from render.eyes import part_textures

    for name, part in face.parts.items():
        if part.material in materials.UNRENDERED_PART_MATERIALS:
            continue  # lash cards, occlusion and lacrimal strips: kept on the face, not rendered
        mesh = part.mesh
        textures, uv = part_textures(face, name)
        out.append(ShapeSpec("part_" + name.replace(".", "_"), name, mesh.vertices, mesh.faces,
                             mesh.vertex_normals,
                             materials.part_bsdf(part.material, textures=textures), uv=uv))
    return out


#: The skin's per-vertex weights that a tear sets: a triangle where either is not 0 keeps the
#: skin's whole BSDF tree when the skin is split (:func:`render_specs`).
TEAR_WEIGHTS = (materials.WETNESS_ATTRIBUTE, materials.SUBMERGED_ATTRIBUTE)


#: Whether renderers split the skin (:func:`render_specs`); ``fxgen bench noise`` turns it off
#: to measure the whole tree on every triangle, as fxgen rendered before.
SPLIT_SKIN = True


#: One Mitsuba object for equal BSDFs and bitmaps across a scene's meshes
#: (:class:`render.mesh_adapter.PluginCache`). False: each mesh loads its own, as before, for
#: the earlier rows of ``fxgen bench noise`` (the images are the same to the bit).
SHARE_PLUGINS = True


def render_specs(specs, skin=None) -> list[ShapeSpec]:
    """``specs`` as a renderer loads them: the skin split into parts by where its blend weights
    are constant (:mod:`render.split`; ``skin``: its :func:`skin_parts` where the caller has
    them), every other mesh as it is. Exports keep the whole skin."""
    return [p for s in specs
            for p in ((skin or skin_parts(s)).specs() if s.key == "skin" else [s])]


def skin_parts(spec):
    """The skin ``spec`` as :func:`render_specs` loads it, for writing new weights in place
    (:class:`render.split.SplitMesh`)."""
    from render.split import SplitMesh

    return SplitMesh(spec, whole=TEAR_WEIGHTS, split=SPLIT_SKIN)


def build_shapes(specs) -> dict:
    """Mitsuba meshes for :class:`ShapeSpec` values, by key (through the one mesh adapter)."""
    from render.mesh_adapter import PluginCache, to_mitsuba

    # equal BSDFs and bitmaps loaded once (the skin's parts, the eyes)
    plugins = PluginCache(share=SHARE_PLUGINS)
    return {
        s.key: to_mitsuba(s.name, s.vertices, s.faces, s.bsdf, normals=s.normals,
                          attributes=s.attributes, interior=s.interior, uv=s.uv,
                          plugins=plugins)
        for s in specs
    }


def primary_dict(nested: dict) -> dict:
    """``nested`` (an integrator dict) wrapped in ``primaryaov``
    (:func:`render.integrator._primary_class`): the same image, plus the tear mask's cells and
    the pixel-centre depth and normals as AOVs, from the same render (JIT variants only)."""
    from fxgen.spec.scene import MASK_SUBPIXELS
    from render.integrator import PRIMARY_NAME

    return {"type": PRIMARY_NAME, "nested": nested, "subpixels": MASK_SUBPIXELS}


def scene_dict(camera: CameraPreset, rig: LightRig, settings: RenderSettings, shapes: dict,
               *, moments: bool = False, aovs: bool = False) -> dict:
    """The whole scene dict: integrator, sensor, emitters and the given shapes.

    ``moments`` wraps the integrator in :func:`moment_dict` (for the variance image), ``aovs``
    that in :func:`primary_dict` (masks, depth and normals from the render); the default
    leaves it as the settings name it, as exported scenes need (the ``mitsuba`` command line
    knows no fxgen integrator).
    """
    integrator = integrator_dict(settings)
    if moments:
        integrator = moment_dict(integrator)
    if aovs:
        integrator = primary_dict(integrator)
    scene = {
        "type": "scene",
        "integrator": integrator,
        "sensor": sensor_dict(camera, settings),
    }
    weights = (emitter_weights(rig, camera.target,
                               np.asarray(camera.origin, float) - np.asarray(camera.target, float))
               if getattr(settings, "emitter_sampling", "uniform") in ("contribution", "local")
               else None)
    scene.update(light_dicts(rig, weights))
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

    from render.integrator import register

    register()
    return mi.load_dict(scene, optimize=False)
