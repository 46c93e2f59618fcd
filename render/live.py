"""Stimulus images from one loaded scene, brought to each image in place.

A study renders many images of one face: other times, other expressions, with and without its
tears. Loading the scene for each (the ~300k-triangle head, its hair, eye textures and skin
maps, then a kernel compile when the new scene's objects are new to drjit) cost more than most
renders. A :class:`LiveScene` loads the scene of one *layout* (:func:`layout_key`: the face, the
camera, lights and render settings, the skin model, and which tears are in the scene) once and
writes only what changes from image to image through ``mi.traverse``: the skin's vertex
positions and normals, its wetness and where it lies under water (and so which triangles fall
in which of its parts, :mod:`render.split`; an image whose wetness makes other parts is loaded
anew), the tears' meshes (vertex
and face counts may change), the parts a face's blendshapes move, the hair's control points;
one ``params.update()`` rebuilds the BVH. The tear mask, depth and normals come out of the
same render (the ``primaryaov`` integrator, :mod:`render.integrator`).

Same bits as a fresh load. Everything written is what :func:`render.scene.shape_specs` gives
a fresh scene of that image, normals included (Mitsuba recomputes normals when only positions
are written: those differ from a fresh load's by up to ~2e-7, and from run to run, as its
scatter-add races over two threads), and everything not written depends on the face alone
(the layout key and the rest face say so). The BVH Mitsuba rebuilds answers every ray as a
fresh one does. Mitsuba 3.9.1's ``Scene::parameters_changed`` tells an environment emitter
the scene's bounds *before* it recomputes them (its shadow rays' length comes from them), so
where an update changes the bounds the emitter is told once more (:meth:`LiveScene.update`);
without that, a drop moved far out and back gave other bits than a fresh load. The pixels
whose film sums depend on thread timing are settled (:mod:`render.film`). The tests render a
study both ways and compare every file to the bit, and move a tear far out and back under an
environment light.

One live scene at a time (:class:`SceneKeeper`). drjit compiles the render kernel for the set
of objects registered when it runs: two scenes alive at once made every render compile anew
(7-8 s each) and run about three times slower (each virtual call looped over both scenes'
objects). So a keeper frees its scene before it loads another, and callers order their images
so that one layout's images come together (:func:`cli.jobs` renders a face's without-tear
images first, then its with-tear images tear set by tear set).
"""

from __future__ import annotations

import gc
import json
import logging
import time as _time
from dataclasses import dataclass, field

import numpy as np

from fxgen.errors import InputError

__all__ = ["MODES", "LiveScene", "SceneKeeper", "Stages", "layout_key"]

log = logging.getLogger(__name__)

#: How a :class:`SceneKeeper` gets each image's scene: updated in place where the layout
#: allows, or loaded fresh every image (for comparison; what fxgen did before).
MODES = ("inplace", "fresh")


class Stages:
    """Seconds spent per named stage, summed (a study's or a benchmark's timings)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def add(self, stage: str, seconds: float, count: int = 1) -> None:
        self.seconds[stage] = self.seconds.get(stage, 0.0) + float(seconds)
        self.counts[stage] = self.counts.get(stage, 0) + int(count)

    def timer(self, stage: str):
        """A context manager adding its block's wall time to ``stage``."""
        return _Timed(self, stage)

    def as_dict(self) -> dict:
        return {k: round(v, 4) for k, v in self.seconds.items()}


class _Timed:
    def __init__(self, stages: Stages, stage: str):
        self.stages, self.stage = stages, stage

    def __enter__(self):
        self.start = _time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.stages.add(self.stage, _time.perf_counter() - self.start)
        return False


def layout_key(renderer, frame, with_tear: bool) -> str:
    """What a loaded scene holds besides its geometry, as a string: the camera, lights and
    render settings, the skin model and tear water, whether the skin has the wet look, and
    the names of the tears in the image (none without). Two images with equal keys *and* the
    same rest face differ only in what :meth:`LiveScene.update` writes."""
    stim = renderer.stim
    tears = [name for name, _ in frame.tears] if with_tear else []
    return json.dumps({
        "camera": stim.camera.model_dump(mode="json"),
        "lights": stim.lights.model_dump(mode="json"),
        "settings": renderer.settings.model_dump(mode="json"),
        "skin_model": stim.spec.skin_model,
        "tear_absorption": stim.spec.tear_absorption_per_mm,
        "wet": bool(stim.tears),
        "tears": tears,
        "menisci": [name for name, _ in frame.lid_menisci(with_tear)],
    }, sort_keys=True)


@dataclass
class _Geometry:
    """The arrays an image writes into a loaded scene."""

    meshes: list = field(default_factory=list)  # (key, vertices, faces or None, normals, attrs)
    hair: list = field(default_factory=list)  # render.hair.HairSpec


class LiveScene:
    """The loaded scene of one layout, brought to any image of that layout in place.

    ``load_s``: building and loading it; after :meth:`update`, ``upload_s`` (building and
    copying the arrays) and ``update_s`` (Mitsuba's ``params.update()``: the BVH rebuild).
    """

    def __init__(self, renderer, frame, with_tear: bool):
        from render.scene import load_scene

        start = _time.perf_counter()
        self.renderer = renderer
        self.key = layout_key(renderer, frame, with_tear)
        self.face = frame.face.rest_face  # kept alive: compared by identity
        self.with_tear = bool(with_tear)
        scene, self.skin = renderer.scene_and_skin(frame, with_tear=with_tear, aovs=True)
        self.scene = load_scene(scene)
        self.params = None
        self.load_s = _time.perf_counter() - start
        self.upload_s = self.update_s = 0.0
        self.images = 1

    def accepts(self, renderer, frame, with_tear: bool) -> bool:
        """Whether ``frame``'s image (with or without its tears) can be had by :meth:`update`."""
        return (frame.face.rest_face is self.face
                and layout_key(renderer, frame, with_tear) == self.key)

    def _geometry(self, frame) -> _Geometry | None:
        """What changes from image to image: see the module text. Equal to what
        :func:`render.scene.shape_specs` puts in a fresh scene of the image (the skin's parts,
        :mod:`render.split`, with their faces under the image's wetness); None when the
        image's wetness splits the skin into other parts than the loaded ones."""
        from render.materials import SUBMERGED_ATTRIBUTE, UNRENDERED_PART_MATERIALS
        from render.scene import meniscus_key, tear_key
        from render.submersion import submerged_weight

        face = frame.face
        tears = frame.tears if self.with_tear else ()
        out = _Geometry()
        attrs = None
        if self.renderer.stim.tears:  # the wet-skin BSDF: wetness and water contact
            wet = frame.wetness if self.with_tear else None
            w = np.zeros(len(face.skin.vertices), np.float32) if wet is None else wet
            attrs = {"vertex_wetness": np.clip(np.asarray(w, np.float32), 0.0, 1.0),
                     SUBMERGED_ATTRIBUTE: submerged_weight(face.skin.vertices, tears)}
        # the skin's parts: the same vertices, each its own faces (they move with the wetness)
        parts = self.skin.faces(attrs)
        if parts is None:
            return None
        for key, faces in parts:
            out.meshes.append((key, face.skin.vertices, faces if attrs is not None else None,
                               face.skin.vertex_normals, attrs))
        for name, mesh in tears:
            out.meshes.append((tear_key(name), mesh.vertices, mesh.faces, mesh.vertex_normals,
                               None))
        for name, mesh in frame.lid_menisci(self.with_tear):
            out.meshes.append((meniscus_key(name), mesh.vertices, mesh.faces,
                               mesh.vertex_normals, None))
        if face.morphs is not None:  # blendshapes move the parts too (lids, jaw, eyes)
            for name, part in face.parts.items():
                if part.material not in UNRENDERED_PART_MATERIALS:
                    out.meshes.append(("part_" + name.replace(".", "_"), part.mesh.vertices,
                                       None, part.mesh.vertex_normals, None))
        out.hair = self.renderer.hair_specs(frame, with_tear=self.with_tear)
        return out

    def update(self, renderer, frame, with_tear: bool) -> bool:
        """Bring the scene to ``frame``'s image (:meth:`accepts` must hold); False (the scene
        untouched) when the image's wetness splits the skin into other parts, which needs a
        scene loaded anew."""
        import mitsuba as mi

        from render.hair import set_scene_hair
        from render.mesh_adapter import set_scene_geometry

        if not self.accepts(renderer, frame, with_tear):
            raise InputError("LiveScene.update: the image needs another scene")
        self.renderer = renderer
        start = _time.perf_counter()
        geometry = self._geometry(frame)
        if geometry is None:
            return False
        if self.params is None:
            self.params = mi.traverse(self.scene)
        for key, vertices, faces, normals, attrs in geometry.meshes:
            set_scene_geometry(self.params, key, vertices, faces, normals, attrs, update=False)
        for spec in geometry.hair:
            set_scene_hair(self.params, spec, update=False)
        mid = _time.perf_counter()
        before = _bounds(self.scene)
        self.params.update()
        if _bounds(self.scene) != before and "environment.sampling_weight" in self.params:
            # Mitsuba 3.9.1 tells the environment the scene's bounds before it recomputes
            # them: once more, now that they are right (nothing else changes).
            self.params.set_dirty("environment.sampling_weight")
            self.params.update()
        self.upload_s, self.update_s = mid - start, _time.perf_counter() - mid
        self.images += 1
        return True

    def render(self):
        """The image the scene is at now (:class:`render.pair.Image`)."""
        from render.pair import render_loaded

        return render_loaded(self.scene, self.renderer.settings, with_tear=self.with_tear)

    def close(self) -> None:
        self.scene = self.params = None


def _bounds(scene) -> tuple:
    b = scene.bbox()
    return tuple(float(v) for v in (*b.min, *b.max))


class SceneKeeper:
    """At most one :class:`LiveScene`, reused for every image it :meth:`~LiveScene.accepts`
    (``mode="inplace"``), else freed and a new one loaded; ``mode="fresh"`` loads every image
    anew. ``stages`` (a :class:`Stages`) gets ``scene_load``, ``scene_upload``, ``scene_update``
    (Mitsuba's BVH rebuild) and ``render`` (``mi.render``) seconds."""

    def __init__(self, mode: str = "inplace", stages: Stages | None = None):
        if mode not in MODES:
            raise InputError(f"unknown scene mode {mode!r}; valid: {', '.join(MODES)}")
        self.mode = mode
        self.live: LiveScene | None = None
        self.stages = stages if stages is not None else Stages()
        self.loads = self.updates = 0

    def image(self, renderer, frame, *, with_tear: bool):
        """``frame``'s image with or without its tears (:class:`render.pair.Image`)."""
        live = self.live
        if (live is not None and self.mode == "inplace" and live.accepts(renderer, frame, with_tear)
                and live.update(renderer, frame, with_tear)):
            self.updates += 1
            self.stages.add("scene_upload", live.upload_s)
            self.stages.add("scene_update", live.update_s)
        else:
            self.close()
            live = self.live = LiveScene(renderer, frame, with_tear)
            self.loads += 1
            self.stages.add("scene_load", live.load_s)
        img = live.render()
        self.stages.add("render", img.seconds)
        self.stages.add("aovs", img.aov_seconds)
        return img

    def close(self) -> None:
        """Free the live scene (and let drjit reuse its objects' ids for the next one)."""
        if self.live is not None:
            self.live.close()
            self.live = None
            gc.collect()
