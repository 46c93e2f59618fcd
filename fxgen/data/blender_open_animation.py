"""Open an fxgen ``animation.glb`` in Blender with its timeline set.

    blender --python blender_open_animation.py -- animation.glb

(``fxgen mesh`` writes this script beside the GLB; with no path after ``--`` it opens the
``animation.glb`` next to it.) Blender's glTF importer reads the morph targets as shape keys and
their weights as an action, but leaves the scene at 24 fps and frames 1-250. This script imports
the file, then sets the scene's frame rate to the animation's key rate and its frame range to
the keys (the GLB scene's extras ``fps``, ``time_start_s``, ``time_end_s``), so that each frame
of the timeline is one frame of the animation, and the PLY frame of the same number.
"""

import sys
from pathlib import Path

import bpy


def open_animation(path) -> None:
    scene = bpy.context.scene
    extras = {}
    try:  # the scene extras, read before the import so that its keys land on whole frames
        import json
        import struct

        data = Path(path).read_bytes()
        length = struct.unpack_from("<I", data, 12)[0]
        doc = json.loads(data[20:20 + length])
        extras = doc["scenes"][doc.get("scene", 0)].get("extras", {})
    except (OSError, ValueError, KeyError, IndexError, struct.error):
        pass
    fps = int(extras.get("fps", 0) or 0)
    if fps > 0:
        scene.render.fps, scene.render.fps_base = fps, 1.0
    bpy.ops.import_scene.gltf(filepath=str(path))
    if fps > 0:
        scene.frame_start = int(round(float(extras.get("time_start_s", 0.0)) * fps))
        scene.frame_end = int(round(float(extras.get("time_end_s", 0.0)) * fps))
        scene.frame_set(scene.frame_start)


if __name__ == "__main__":
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    open_animation(args[0] if args else Path(__file__).with_name("animation.glb"))
