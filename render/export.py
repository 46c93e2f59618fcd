"""A stimulus's scene as Mitsuba XML plus PLY meshes (and hair curve files), for the
``mitsuba`` command line.

The XML is written from the same scene dict that fxgen renders (:func:`render.scene.scene_dict`),
with every mesh replaced by a ``ply`` shape whose bytes Mitsuba's own ``Mesh.write_ply`` made
(positions, normals, texture coordinates, faces and per-vertex attributes such as
``vertex_wetness``), and every bitmap texture held as an array written as an OpenEXR file, in memory: the
files are :mod:`outputs`' to write. An environment map is referenced beside the XML.

Mitsuba 3.9.1 ships no dict-to-XML writer (there is no ``mitsuba.python.xml``), so
:func:`dict_to_xml` is ours: it covers the plugin types fxgen's scenes use.
"""

from __future__ import annotations

import logging
import shutil
import subprocess
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

log = logging.getLogger(__name__)

#: Plugin type -> XML tag, for the types fxgen's scene dicts contain.
PLUGIN_TAGS: dict[str, str] = {
    "scene": "scene",
    **{t: "integrator" for t in ("path", "volpath", "direct", "aov", "volpathmis")},
    **{t: "sensor" for t in ("perspective", "thinlens", "orthographic")},
    **{t: "sampler" for t in ("independent", "stratified", "multijitter", "ldsampler")},
    **{t: "film" for t in ("hdrfilm",)},
    **{t: "rfilter" for t in ("box", "gaussian", "tent")},
    **{t: "emitter" for t in ("area", "constant", "envmap", "point", "directional")},
    **{t: "bsdf" for t in ("principled", "blendbsdf", "dielectric", "roughdielectric",
                           "diffuse", "thindielectric", "conductor", "plastic", "twosided",
                           "hair", "normalmap", "bumpmap")},
    **{t: "texture" for t in ("mesh_attribute", "bitmap", "checkerboard")},
    **{t: "medium" for t in ("homogeneous",)},
    **{t: "phase" for t in ("isotropic", "hg")},
    **{t: "shape" for t in ("rectangle", "ply", "obj", "sphere", "disk", "serialized",
                            "bsplinecurve", "linearcurve")},
}


class XmlDefault:
    """A property written as a reference to a parameter with a default, ``value="$name"``, with
    ``<default name="name" value="..."/>`` at the top of the scene: ``mitsuba -D name=...``
    then sets it (Mitsuba's own example scenes declare ``spp``, ``resx`` and ``resy`` so)."""

    def __init__(self, name: str, value: int):
        self.name, self.value = name, int(value)


#: Scene properties exported as parameters: (path of dicts in the scene, parameter name).
XML_DEFAULTS = ((("sensor", "sampler", "sample_count"), "spp"),
                (("sensor", "film", "width"), "resx"),
                (("sensor", "film", "height"), "resy"),
                (("sensor", "sampler", "seed"), "seed"))


def with_xml_defaults(scene: dict) -> dict:
    """``scene`` with each property of :data:`XML_DEFAULTS` it has made an :class:`XmlDefault`
    (a copy: the dicts on the way are copied, nothing else)."""
    scene = dict(scene)
    for path, name in XML_DEFAULTS:
        node = scene
        for key in path[:-1]:
            child = node.get(key)
            if not isinstance(child, dict):
                break
            child = dict(child)
            node[key] = child
            node = child
        else:
            if isinstance(node.get(path[-1]), (int, np.integer)):
                node[path[-1]] = XmlDefault(name, node[path[-1]])
    return scene


def _defaults(d, found: dict) -> dict:
    """Every :class:`XmlDefault` under ``d``: name -> value."""
    for v in (d.values() if isinstance(d, dict) else ()):
        if isinstance(v, XmlDefault):
            found[v.name] = v.value
        elif isinstance(v, dict):
            _defaults(v, found)
    return found


def _num(v: float) -> str:
    return repr(float(v))


def _matrix(value) -> str:
    m = np.array(value.matrix, dtype=np.float64).reshape(4, 4)
    return " ".join(_num(x) for x in m.ravel())


def _element(name: str | None, value, indent: str, *, top: bool = False) -> list[str]:
    """XML lines for one dict entry: a property ``name``, or at the scene level (``top``) an id."""
    attr = f" name={quoteattr(name)}" if name is not None else ""
    if isinstance(value, dict):
        kind = value.get("type")
        if kind == "rgb":
            rgb = ", ".join(_num(v) for v in value["value"])
            return [f"{indent}<rgb{attr} value={quoteattr(rgb)}/>"]
        if kind not in PLUGIN_TAGS:
            raise ValueError(f"cannot write plugin type {kind!r} as XML; known: {', '.join(PLUGIN_TAGS)}")
        tag = PLUGIN_TAGS[kind]
        # Children of the scene are named by id; nested objects by their property name.
        if top and name is not None:
            attr = f" id={quoteattr(name)}"
        head = f"{indent}<{tag}" + (f' type="{kind}"' if tag != "scene" else ' version="3.0.0"') + f"{attr}>"
        lines = [head]
        for key, sub in value.items():
            if key == "type":
                continue
            lines += _element(key, sub, indent + "    ", top=(tag == "scene"))
        lines.append(f"{indent}</{tag}>")
        return lines
    if isinstance(value, XmlDefault):
        return [f"{indent}<integer{attr} value=\"${value.name}\"/>"]
    if hasattr(value, "matrix"):
        return [f"{indent}<transform{attr}>", f'{indent}    <matrix value="{_matrix(value)}"/>',
                f"{indent}</transform>"]
    if isinstance(value, bool):
        return [f"{indent}<boolean{attr} value=\"{str(value).lower()}\"/>"]
    if isinstance(value, (int, np.integer)):
        return [f"{indent}<integer{attr} value=\"{int(value)}\"/>"]
    if isinstance(value, (float, np.floating)):
        return [f"{indent}<float{attr} value=\"{_num(value)}\"/>"]
    if isinstance(value, str):
        return [f"{indent}<string{attr} value={quoteattr(value)}/>"]
    raise ValueError(f"cannot write {name!r} = {value!r} as XML")


def dict_to_xml(scene: dict) -> str:
    """A Mitsuba 3 XML document for a scene dict in the ``mi.load_dict`` convention.

    Meshes must already be file shapes (``ply``): live ``mi.Mesh`` objects have no XML form.
    Each :class:`XmlDefault` property is written as ``$name`` with its ``<default>`` first.
    """
    if scene.get("type") != "scene":
        raise ValueError("expected a dict of type 'scene'")
    lines = _element(None, scene, "")
    defaults = [f"    <default name={quoteattr(k)} value=\"{v}\"/>"
                for k, v in _defaults(scene, {}).items()]
    lines[1:1] = defaults
    return '<?xml version="1.0" encoding="utf-8"?>\n' + "\n".join(lines) + "\n"


def scene_files(scene: dict, shape_specs, hair=()) -> tuple[dict[str, bytes], dict[str, str]]:
    """The files of ``scene`` (its meshes given as :class:`render.scene.ShapeSpec`), in memory.

    ``scene`` is a scene dict without meshes (as :func:`render.scene.scene_dict` gives for an
    empty ``shapes``); each shape spec becomes ``meshes/<key>.ply`` plus a ``ply`` shape, each
    hair group (:class:`render.hair.HairSpec`) ``curves/<key>.txt`` plus a ``bsplinecurve``
    shape, an environment map ``textures/<name>``, and a bitmap texture given as an array (the eyes' iris,
sclera and cornea mask) ``textures/<key>_<property path>.exr``. Returns ``({relative path: bytes},
    {relative path: source file to copy})``: ``scene.xml``, the meshes and curves, and the
    environment map.
    """
    import mitsuba as mi

    from render.scene import build_shapes

    scene = dict(scene)
    integrator = scene.get("integrator", {})
    if integrator.get("type") == "tearpath":
        log.warning("the mitsuba command line has no 'tearpath' integrator: the exported scene "
                    "uses 'path' (the same light transport, without see-through shadow rays; "
                    "noisier under tears)")
        scene["integrator"] = {k: v for k, v in integrator.items()
                               if k not in ("emitter_selection", "mirror_light")} | {"type": "path"}
    files: dict[str, bytes] = {}
    copies: dict[str, str] = {}
    env = scene.get("environment")
    if env is not None and env.get("type") == "envmap":
        rel = f"textures/{Path(env['filename']).name}"
        copies[rel] = env["filename"]
        scene["environment"] = {**env, "filename": rel}
    meshes = build_shapes(shape_specs)
    for spec in shape_specs:
        rel = f"meshes/{spec.key}.ply"
        stream = mi.MemoryStream()
        meshes[spec.key].write_ply(stream)
        files[rel] = bytes(stream.raw_buffer())
        bsdf = _bitmaps_to_files(spec.bsdf, f"textures/{spec.key}", files)
        shape = {"type": "ply", "filename": rel, "bsdf": bsdf}
        if spec.interior is not None:
            shape["interior"] = spec.interior
        scene[spec.key] = shape
    from render.hair import curve_file_text

    for spec in hair:
        rel = f"curves/{spec.key}.txt"
        files[rel] = curve_file_text(spec.counts, spec.control_points).encode("ascii")
        scene[spec.key] = {"type": "bsplinecurve", "filename": rel, "bsdf": spec.bsdf}
    files["scene.xml"] = dict_to_xml(with_xml_defaults(scene)).encode("utf-8")
    return files, copies


def _bitmaps_to_files(d, stem: str, files: dict[str, bytes]):
    """``d`` with each ``bitmap`` whose pixels are an array (``data``) given a ``filename``
    instead: an OpenEXR file (float, linear) ``<stem>_<property path>.exr`` added to ``files``."""
    if not isinstance(d, dict):
        return d
    if d.get("type") == "bitmap" and isinstance(d.get("data"), np.ndarray):
        import mitsuba as mi

        rel = f"{stem}.exr"
        stream = mi.MemoryStream()
        pixels = np.array(d["data"], dtype=np.float32, order="C", copy=True)  # writable for Mitsuba
        mi.Bitmap(pixels).write(stream, mi.Bitmap.FileFormat.OpenEXR)
        files[rel] = bytes(stream.raw_buffer())
        return {**{k: v for k, v in d.items() if k != "data"}, "filename": rel}
    return {k: _bitmaps_to_files(v, f"{stem}_{k}", files) for k, v in d.items()}


def stimulus_scene_files(renderer, frame, *, with_tear: bool = True):
    """The files of one image of a stimulus (see :func:`scene_files`): ``renderer`` is the
    stimulus's :class:`render.pair.Renderer`, ``frame`` the geometry at its time."""
    from render.scene import scene_dict

    stim = renderer.stim
    scene = scene_dict(stim.camera, stim.lights, stim.settings, {})
    # the mitsuba command line renders the whole spp in one call (fxgen's passes are its own)
    scene["sensor"]["sampler"]["sample_count"] = int(stim.settings.spp)
    return scene_files(scene, renderer.shape_specs(frame, with_tear=with_tear),
                       renderer.hair_specs(frame, with_tear=with_tear))


def mitsuba_cli() -> list[str]:
    """The command that runs Mitsuba's command-line renderer."""
    exe = shutil.which("mitsuba")
    if exe:
        return [exe]
    import sys

    return [sys.executable, "-m", "mitsuba"]


def render_with_cli(xml: Path, out_exr: Path, *, variant: str, spp: int | None = None,
                    seed: int | None = None, resolution: tuple[int, int] | None = None,
                    threads: int | None = None, timeout: float = 600) -> float:
    """Render ``xml`` with the ``mitsuba`` command line to ``out_exr``; the seconds it took.
    ``spp``, ``seed`` and ``resolution`` (width, height) override the scene's own through its
    parameters (``-D spp=...``, :data:`XML_DEFAULTS`)."""
    import time

    cmd = [*mitsuba_cli(), "-m", variant, "-o", str(out_exr)]
    given = {"spp": spp, "seed": seed}
    if resolution is not None:
        given.update(resx=resolution[0], resy=resolution[1])
    for name, value in given.items():
        if value is not None:
            cmd += ["-D", f"{name}={int(value)}"]
    if threads:
        cmd += ["-t", str(threads)]
    cmd.append(str(xml))
    start = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False,
                          cwd=Path(xml).parent)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"mitsuba failed ({done.returncode}): {done.stderr[-2000:] or done.stdout[-2000:]}")
    return seconds
