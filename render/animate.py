"""Animations: one scene brought to each frame, updating it in place between frames.

Update strategy (``mode="inplace"``, the default). The scene is loaded once. Each frame writes
the skin's new vertex positions, normals and wetness (into each of its parts,
:mod:`render.split`, with the part's faces under the new wetness), and each tear's new
vertices, faces and normals,
through ``mi.traverse(scene)`` (:func:`render.mesh_adapter.set_scene_geometry`) and one
``params.update()``, which rebuilds the BVH and never recompiles the render kernel. On a face
with blendshapes the parts (eyeballs, teeth, gums) move with the expression and are written the
same way. Hair
curves (:mod:`render.hair`) follow the skin: their control points are rebuilt on the frame's
skin and written the same way (same curves, new positions). Mitsuba 3.9.1
accepts a *different* vertex and face count through these parameters (measured: a mesh grown
from 162 to 642 vertices and back renders right), so a growing tear is updated in place too.
Only when the *set* of tears changes (a tear appears, or a drop falls out of existence), or the
wetness splits the skin into other parts, is the scene rebuilt, with ``mi.load_dict``. ``mode="rebuild"`` rebuilds every frame (for comparison).

This module renders; writing the frames is :mod:`outputs`' (the command line runs the loop).
"""

from __future__ import annotations

import time as _time

import numpy as np

from fxgen.errors import InputError
from render.pair import Renderer, render_image
from render.scene import load_scene, meniscus_key, tear_key

__all__ = ["MODES", "AnimationScene"]

MODES = ("inplace", "rebuild")


class AnimationScene:
    """The scene of an animation of one stimulus, brought to each frame.

    After :meth:`update`, ``upload_s`` and ``update_s`` hold the seconds spent building or
    copying the arrays and in Mitsuba's update (``params.update()``'s BVH rebuild, or
    ``mi.load_dict``), and ``rebuilt`` whether the scene was loaded anew.
    """

    def __init__(self, renderer: Renderer, mode: str = "inplace"):
        if mode not in MODES:
            raise InputError(f"unknown animation mode {mode!r}; valid: {', '.join(MODES)}")
        self.renderer = renderer
        self.mode = mode
        self.scene = None
        self.params = None
        self.tear_names: tuple = ()
        self.has_wetness = bool(renderer.stim.tears)
        self.upload_s = self.update_s = 0.0
        self.rebuilt = False

    def _load(self, frame) -> None:
        s0 = _time.perf_counter()
        # No moments: an animation writes display frames only, no variance image.
        scene_dict, self.skin = self.renderer.scene_and_skin(frame, with_tear=True, moments=False)
        s1 = _time.perf_counter()
        self.scene = load_scene(scene_dict)
        self.params = None
        self.tear_names = tuple(name for name, _ in frame.tears) + tuple(
            name for name, _ in frame.lid_menisci(True))
        self.upload_s, self.update_s = s1 - s0, _time.perf_counter() - s1

    def update(self, frame) -> bool:
        """Bring the scene to ``frame``; True if it had to be (re)loaded."""
        import mitsuba as mi

        from render.hair import set_scene_hair
        from render.mesh_adapter import set_scene_geometry

        names = tuple(name for name, _ in frame.tears) + tuple(
            name for name, _ in frame.lid_menisci(True))
        self.rebuilt = self.scene is None or self.mode == "rebuild" or names != self.tear_names
        start = _time.perf_counter()
        attrs = parts = None
        if not self.rebuilt and self.has_wetness:
            from render.materials import SUBMERGED_ATTRIBUTE
            from render.submersion import submerged_weight

            attrs = {"vertex_wetness": np.clip(frame.wetness, 0, 1),
                     SUBMERGED_ATTRIBUTE: submerged_weight(frame.face.skin.vertices, frame.tears)}
        if not self.rebuilt:
            parts = self.skin.faces(attrs)  # the skin's parts under this frame's wetness
            self.rebuilt = parts is None  # other parts than the loaded scene's
        if self.rebuilt:
            self.scene = None  # free the old scene before loading the new one
            self._load(frame)
            return True
        if self.params is None:
            self.params = mi.traverse(self.scene)
        # The skin's parts share its vertices, each with its own faces: the normals are
        # written (Mitsuba would recompute each part's from its own faces, wrong at its edges).
        normals = frame.face.skin.vertex_normals
        for key, faces in parts:
            set_scene_geometry(self.params, key, frame.face.skin.vertices,
                               faces if attrs is not None else None, normals, attributes=attrs,
                               update=False)
        for name, mesh in frame.tears:
            set_scene_geometry(self.params, tear_key(name), mesh.vertices, mesh.faces,
                               mesh.vertex_normals, update=False)
        if frame.face.morphs is not None:  # blendshapes move the parts too (lids, jaw, eyes)
            from render.materials import UNRENDERED_PART_MATERIALS

            for name, part in frame.face.parts.items():
                if part.material not in UNRENDERED_PART_MATERIALS:
                    set_scene_geometry(self.params, "part_" + name.replace(".", "_"),
                                       part.mesh.vertices, update=False)
        for name, mesh in frame.lid_menisci(True):  # the face's own lid menisci move with it
            set_scene_geometry(self.params, meniscus_key(name), mesh.vertices, mesh.faces,
                               mesh.vertex_normals, update=False)
        for spec in self.renderer.hair_specs(frame, with_tear=True):  # hair rides on the skin
            set_scene_hair(self.params, spec, update=False)
        mid = _time.perf_counter()
        self.params.update()
        self.upload_s, self.update_s = mid - start, _time.perf_counter() - mid
        return False

    def render(self) -> tuple[np.ndarray, float]:
        """The current frame: raw (h, w, 4) float32 pixels and the seconds ``mi.render`` took."""
        return render_image(self.scene, self.renderer.settings)
