"""Faces from meshes a user brings: OBJ, PLY, STL, GLB/glTF, plus a landmarks file.

A mesh is read with its vertex order kept (vertex ids in a landmarks file, and any per-vertex
data a user keeps beside the mesh, stay valid), scaled to millimetres by the landmarks file's
``units``, and its landmarks are snapped onto the scaled surface.

The landmarks file (JSON, or TOML when its name ends in ``.toml``)::

    {
      "units": "cm",                       # "mm" | "cm" | "m" | millimetres per mesh unit
      "points": {"glabella": [0.0, 7.1, 9.3], "nose_tip": [0.0, 3.2, 11.0]},
      "vertices": {"chin": 1234}           # optional: landmarks given as vertex ids
    }

Points are in the mesh's own units. Landmark names may be any string; features that need a
particular landmark check for it with :meth:`fxgen.face.model.Face.require_landmarks`.
"""

from __future__ import annotations

import json
import logging
import math
import re
import tomllib
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import trimesh

from fxgen.constants import DEFAULT_SKIN_TONE, SNAP_TOLERANCE_MM
from fxgen.errors import InputError
from fxgen.face.model import Face
from fxgen.proximity import closest_points_on_surface

__all__ = [
    "SUPPORTED_MESH_EXTENSIONS",
    "UNITS_MM",
    "load_face",
    "read_landmarks",
]

log = logging.getLogger(__name__)

#: Mesh file extensions :func:`load_face` reads (lower case; the test is case-insensitive).
SUPPORTED_MESH_EXTENSIONS: tuple[str, ...] = (".obj", ".ply", ".stl", ".glb", ".gltf")

#: Named units a landmarks file may give, as millimetres per unit.
UNITS_MM: Mapping[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0}

_LANDMARK_KEYS = ("units", "points", "vertices")


# --------------------------------------------------------------------------------------------
# Landmarks file
# --------------------------------------------------------------------------------------------


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def read_landmarks(path) -> tuple[float, dict[str, np.ndarray], dict[str, int]]:
    """Read a landmarks file (JSON; TOML when the name ends in ``.toml``).

    Parameters
    ----------
    path : str or os.PathLike
        The file. Keys: ``"units"`` (required: ``"mm"``, ``"cm"``, ``"m"`` or a positive number
        of millimetres per mesh unit), ``"points"`` (``{name: [x, y, z]}`` in mesh units) and
        optionally ``"vertices"`` (``{name: vertex_id}``). At least one of ``"points"`` and
        ``"vertices"`` must be present; either may be empty. Other keys are ignored with a
        logged warning.

    Returns
    -------
    mm_per_unit : float
        Millimetres per mesh unit.
    points : dict[str, (3,) float]
        Landmark points in the mesh's units (not yet scaled or snapped).
    vertex_ids : dict[str, int]
        Landmarks given as vertex ids (not yet checked against a mesh).

    Raises
    ------
    InputError
        The file is missing, unreadable or not valid JSON/TOML, or a key or value is not what
        is expected; the message names the file, the key and what was expected.
    """
    p = Path(path)
    if not p.is_file():
        what = "is a directory, not a file" if p.is_dir() else "does not exist"
        raise InputError(f"landmarks file {str(p)!r} {what}")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"landmarks file {str(p)!r} cannot be read: {exc}") from exc

    if p.suffix.lower() == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"landmarks file {str(p)!r} is not valid TOML: {exc}") from exc
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(
                f"landmarks file {str(p)!r} is not valid JSON: {exc.msg} "
                f"(line {exc.lineno}, column {exc.colno})"
            ) from exc
    if not isinstance(data, dict):
        raise InputError(
            f"landmarks file {str(p)!r} must hold an object with keys 'units' and 'points', "
            f"not a {type(data).__name__}"
        )
    extra = sorted(set(data) - set(_LANDMARK_KEYS))
    if extra:
        log.warning("landmarks file %r: ignoring unknown keys %s", str(p), extra)

    valid_units = ", ".join(repr(u) for u in UNITS_MM) + " or a positive number"
    if "units" not in data:
        raise InputError(
            f"landmarks file {str(p)!r} lacks 'units' (expected {valid_units} of millimetres "
            f"per mesh unit)"
        )
    units = data["units"]
    if isinstance(units, str):
        if units not in UNITS_MM:
            raise InputError(
                f"landmarks file {str(p)!r}: 'units' is {units!r}, which is not a known unit "
                f"(expected {valid_units})"
            )
        mm_per_unit = UNITS_MM[units]
    elif _is_number(units):
        if not (math.isfinite(units) and units > 0):
            raise InputError(
                f"landmarks file {str(p)!r}: 'units' is {units!r}; a number must be a finite, "
                f"positive count of millimetres per mesh unit (or use {valid_units})"
            )
        mm_per_unit = float(units)
    else:
        raise InputError(
            f"landmarks file {str(p)!r}: 'units' is {units!r} (expected {valid_units})"
        )

    if "points" not in data and "vertices" not in data:
        raise InputError(
            f"landmarks file {str(p)!r} lacks 'points' (expected an object "
            f"{{name: [x, y, z], ...}} in mesh units, and/or 'vertices' {{name: vertex_id}})"
        )

    points: dict[str, np.ndarray] = {}
    raw_points = data.get("points", {})
    if not isinstance(raw_points, dict):
        raise InputError(
            f"landmarks file {str(p)!r}: 'points' must be an object {{name: [x, y, z]}}, "
            f"not a {type(raw_points).__name__}"
        )
    for name, value in raw_points.items():
        ok = (
            isinstance(value, (list, tuple))
            and len(value) == 3
            and all(_is_number(c) and math.isfinite(c) for c in value)
        )
        if not ok:
            raise InputError(
                f"landmarks file {str(p)!r}: points[{name!r}] is {value!r} "
                f"(expected a list of 3 finite numbers [x, y, z])"
            )
        points[str(name)] = np.asarray(value, dtype=np.float64)

    vertex_ids: dict[str, int] = {}
    raw_vertices = data.get("vertices", {})
    if not isinstance(raw_vertices, dict):
        raise InputError(
            f"landmarks file {str(p)!r}: 'vertices' must be an object {{name: vertex_id}}, "
            f"not a {type(raw_vertices).__name__}"
        )
    for name, value in raw_vertices.items():
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
            raise InputError(
                f"landmarks file {str(p)!r}: vertices[{name!r}] is {value!r} "
                f"(expected a non-negative integer vertex id)"
            )
        if name in points:
            raise InputError(
                f"landmarks file {str(p)!r}: landmark {name!r} is given both in 'points' and "
                f"in 'vertices' (expected one of them)"
            )
        vertex_ids[str(name)] = int(value)
    return mm_per_unit, points, vertex_ids


# --------------------------------------------------------------------------------------------
# Mesh files
# --------------------------------------------------------------------------------------------


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (``v``) in file order and fan-triangulated faces (``f``) of an OBJ file.

    trimesh's OBJ loader splits by object/material and then duplicates or reorders vertices
    (even with ``maintain_order=True``), so geometry is parsed here. Texture coordinates,
    normals, groups and materials are ignored; negative (relative) indices are honoured.
    """
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"mesh file {str(path)!r} cannot be read: {exc}") from exc
    text = "\n" + text.replace("\r\n", "\n").replace("\r", "\n").replace("\\\n", " ") + "\n"

    n_v_lines = len(re.findall(r"^[ \t]*v[ \t]", text, flags=re.M))
    v_rows = re.findall(
        r"^[ \t]*v[ \t]+([^\s#]+)[ \t]+([^\s#]+)[ \t]+([^\s#]+)", text, flags=re.M
    )
    if len(v_rows) != n_v_lines:
        raise InputError(
            f"mesh file {str(path)!r}: {n_v_lines - len(v_rows)} 'v' lines do not hold "
            f"3 coordinates x y z"
        )
    try:
        vertices = np.array(v_rows, dtype=np.float64).reshape(-1, 3)
    except ValueError as exc:
        raise InputError(
            f"mesh file {str(path)!r}: a 'v' line is not 3 numbers x y z ({exc})"
        ) from exc

    f_rows = re.findall(r"^[ \t]*f[ \t]+([^\n#]*)", text, flags=re.M)
    if not f_rows:
        return vertices, np.zeros((0, 3), dtype=np.int64)
    joined = re.sub(r"[ \t]+", " ", "\n".join(f_rows))
    lines = np.array(re.sub(r"^ | $", "", joined, flags=re.M).split("\n"))
    counts = np.char.count(lines, " ").astype(np.int64) + 1
    counts[np.char.str_len(lines) == 0] = 0
    if counts.min() < 3:
        bad = int(np.argmin(counts))
        raise InputError(
            f"mesh file {str(path)!r}: face {bad} ('f' line) has {counts[bad]} corners "
            f"(expected at least 3)"
        )
    tokens = re.sub(r"/\S*", "", joined).split()
    try:
        corners = np.array(tokens, dtype=np.int64)
    except ValueError as exc:
        raise InputError(
            f"mesh file {str(path)!r}: an 'f' line holds a vertex index that is not an integer"
        ) from exc
    if (corners == 0).any():
        raise InputError(
            f"mesh file {str(path)!r}: an 'f' line uses vertex index 0 (OBJ counts from 1)"
        )
    if (corners < 0).any():
        # relative index: -1 is the last vertex defined before this face line
        kinds = np.array(re.findall(r"^[ \t]*([vf])[ \t]", text, flags=re.M))
        v_before = np.cumsum(kinds == "v")[kinds == "f"]
        per_corner = np.repeat(v_before, counts)
        corners = np.where(corners < 0, per_corner + corners, corners - 1)
    else:
        corners = corners - 1

    # fan triangulation: polygon (p0, p1, ..., pk) -> (p0, pi, pi+1)
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    n_tri = counts - 2
    first = np.repeat(starts, n_tri)
    k = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    faces = np.stack([corners[first], corners[first + k], corners[first + k + 1]], axis=1)

    if re.search(r"^[ \t]*o[ \t]+skin[ \t]*$", text, flags=re.M):
        # the layout fxgen.meshio writes: the object named "skin" alone is the skin
        kinds = np.array(re.findall(r"^[ \t]*([vfo])[ \t]", text, flags=re.M))
        names = [n.strip() for n in re.findall(r"^[ \t]*o[ \t]+([^\n]*)", text, flags=re.M)]
        obj_of_line = np.cumsum(kinds == "o") - 1
        skin_obj = names.index("skin")
        v_in = np.flatnonzero(obj_of_line[kinds == "v"] == skin_obj)
        tri_in = np.repeat(obj_of_line[kinds == "f"] == skin_obj, n_tri)
        if len(v_in) and np.all(np.diff(v_in) == 1) and tri_in.any():
            lo, hi = int(v_in[0]), int(v_in[-1]) + 1
            skin_faces = faces[tri_in]
            if skin_faces.min() >= lo and skin_faces.max() < hi:
                others = sorted(set(names) - {"skin"})
                if others:
                    log.info("mesh file %r: reading object 'skin' only; ignoring %s",
                             str(path), others)
                return vertices[lo:hi], skin_faces - lo
        log.warning(
            "mesh file %r: object 'skin' does not hold its own vertices; reading all objects",
            str(path),
        )
    return vertices, faces


def _merge_coincident(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical vertices, numbering the merged ones in order of first appearance."""
    v = vertices + 0.0  # -0.0 -> 0.0 so that it merges with +0.0
    _, first, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(first, kind="stable")  # unique rows in first-appearance order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return v[first[order]], rank[inverse][faces]


def _scene_to_arrays(scene: trimesh.Scene, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate a scene's triangle meshes, node transforms applied, sorted by node name."""
    vertices, faces, offset, skipped = [], [], 0, []
    nodes = sorted(scene.graph.nodes_geometry)
    if "skin" in nodes:  # the layout fxgen.meshio writes: the node "skin" alone is the skin
        if len(nodes) > 1:
            log.info("mesh file %r: reading node 'skin' only; ignoring %s", str(path),
                     [n for n in nodes if n != "skin"])
        nodes = ["skin"]
    for node in nodes:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            skipped.append(f"{node} ({type(geom).__name__})")
            continue
        t = np.asarray(transform, dtype=np.float64)
        v = np.asarray(geom.vertices, dtype=np.float64) @ t[:3, :3].T + t[:3, 3]
        f = np.asarray(geom.faces, dtype=np.int64)
        if np.linalg.det(t[:3, :3]) < 0:  # a mirroring transform flips the winding
            f = f[:, ::-1]
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
    if skipped:
        log.warning("mesh file %r: ignoring nodes without triangles: %s", str(path), skipped)
    if not vertices:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(vertices), np.concatenate(faces)


def _read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) in file units, faces (m, 3) int64, validated; see :func:`load_face`."""
    if not path.is_file():
        what = "is a directory, not a file" if path.is_dir() else "does not exist"
        raise InputError(f"mesh file {str(path)!r} {what}")
    ext = path.suffix.lower()
    if ext not in SUPPORTED_MESH_EXTENSIONS:
        raise InputError(
            f"mesh file {str(path)!r} has unsupported extension {path.suffix!r} "
            f"(supported: {', '.join(SUPPORTED_MESH_EXTENSIONS)})"
        )

    if ext == ".obj":
        vertices, faces = _read_obj(path)
    else:
        try:
            loaded = trimesh.load(str(path), file_type=ext[1:], process=False)
        except Exception as exc:  # trimesh raises many kinds on corrupt files
            raise InputError(
                f"mesh file {str(path)!r} cannot be read as {ext[1:].upper()}: {exc}"
            ) from exc
        if isinstance(loaded, trimesh.Scene):
            vertices, faces = _scene_to_arrays(loaded, path)
        elif isinstance(loaded, trimesh.Trimesh):
            vertices = np.asarray(loaded.vertices, dtype=np.float64)
            faces = np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3)
        elif isinstance(loaded, trimesh.PointCloud) or hasattr(loaded, "entities"):
            n = len(loaded.vertices)  # a PointCloud, or a Path of lines/curves
            kind = "points" if isinstance(loaded, trimesh.PointCloud) else "lines"
            raise InputError(
                f"mesh file {str(path)!r} has no triangles: it holds {kind} only "
                f"({n} vertices; expected a triangle or polygon surface)"
            )
        else:
            raise InputError(
                f"mesh file {str(path)!r} holds a {type(loaded).__name__}, not a triangle mesh"
            )
        if ext == ".stl" and len(faces):
            vertices, faces = _merge_coincident(vertices, faces)

    if len(vertices) == 0:
        raise InputError(f"mesh file {str(path)!r} is empty (no vertices)")
    if len(faces) == 0:
        raise InputError(
            f"mesh file {str(path)!r} has no triangles: it has {len(vertices)} vertices but no "
            f"faces (points or lines only; expected a triangle or polygon surface)"
        )
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        ids = np.flatnonzero(bad)
        raise InputError(
            f"mesh file {str(path)!r} has {len(ids)} vertices with NaN or infinite "
            f"coordinates (first: vertex {int(ids[0])} = {vertices[ids[0]].tolist()})"
        )
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(
            f"mesh file {str(path)!r} has faces that use vertex ids outside 0..{len(vertices) - 1}"
        )
    return vertices, faces


# --------------------------------------------------------------------------------------------
# The face
# --------------------------------------------------------------------------------------------


def load_face(
    path,
    landmarks=None,
    *,
    skin_tone: float = DEFAULT_SKIN_TONE,
    snap_tolerance_mm: float = SNAP_TOLERANCE_MM,
) -> Face:
    """A :class:`~fxgen.face.model.Face` from a user's mesh file and landmarks file.

    Parameters
    ----------
    path : str or os.PathLike
        The mesh: ``.obj``, ``.ply``, ``.stl``, ``.glb`` or ``.gltf``
        (:data:`SUPPORTED_MESH_EXTENSIONS`). Vertex order is kept:

        * OBJ: vertices in ``v``-line order; polygons fan-triangulated; texture coordinates,
          normals, groups and materials ignored (parsed here: trimesh's OBJ loader may
          duplicate or reorder vertices across objects/materials).
        * PLY: as stored (trimesh, ``process=False``).
        * STL stores a triangle soup: bit-identical corner positions are merged, the merged
          vertices numbered in order of first appearance (first corner of the first triangle
          is vertex 0), so a closed STL surface comes back closed.
        * GLB/glTF (and any file that loads as a scene): every triangle mesh node, with its
          node transform applied, concatenated in order of node name (Python string sort);
          within a node, vertices as stored. Nodes without triangles are skipped (logged).
          glTF is nominally in metres: give ``"units": "m"`` if it is.
        * If an OBJ has an object (``o``) named ``skin``, or a GLB/glTF a node named ``skin``
          (the layout :mod:`fxgen.meshio` writes, with parts as further objects), that object
          alone is read as the skin and the others are ignored (logged); parts are not loaded.

        The surface need not be watertight (a warning is logged if it is not).
    landmarks : str or os.PathLike, optional
        A landmarks file (see :func:`read_landmarks`). Its ``units`` scale the mesh to
        millimetres; its points are scaled likewise and snapped to the closest point on the
        surface, and a point farther than ``snap_tolerance_mm`` (after scaling) is an error.
        Vertex-id landmarks take that vertex's position. Without a file the face has no
        landmarks and the mesh is taken to be in millimetres.
    skin_tone : float
        0 (very light) to 1 (very dark).
    snap_tolerance_mm : float
        Largest distance, in mm, from a landmark point to the surface
        (:data:`fxgen.constants.SNAP_TOLERANCE_MM`, 5 mm, by default).

    Returns
    -------
    Face
        ``skin`` in millimetres (built with ``process=False``), the snapped landmarks,
        no parts, ``source=str(path)``, ``params={"mm_per_unit": ...}``.

    Raises
    ------
    InputError
        A missing/unreadable/unsupported/empty mesh file, a mesh without triangles or with
        non-finite vertices, a bad landmarks file, a vertex id out of range, or a landmark too
        far from the surface. The message names the file and what was expected.
    """
    mesh_path = Path(path)
    if not (_is_number(skin_tone) and 0.0 <= skin_tone <= 1.0):
        raise InputError(f"skin_tone is {skin_tone!r} (expected a number from 0 to 1)")
    if not (_is_number(snap_tolerance_mm) and snap_tolerance_mm > 0):
        raise InputError(
            f"snap_tolerance_mm is {snap_tolerance_mm!r} (expected a positive number)"
        )

    vertices, faces = _read_mesh(mesh_path)
    if landmarks is not None:
        mm_per_unit, points, vertex_ids = read_landmarks(landmarks)
    else:
        mm_per_unit, points, vertex_ids = 1.0, {}, {}

    skin = trimesh.Trimesh(vertices=vertices * mm_per_unit, faces=faces, process=False)
    if not skin.is_watertight:
        log.warning(
            "mesh %r is not watertight (open or non-manifold edges); using it as it is",
            str(mesh_path),
        )
    elif skin.volume < 0:
        log.warning("mesh %r is closed but its faces point inwards", str(mesh_path))

    result: dict[str, np.ndarray] = {}
    if points:
        names = list(points)
        raw = np.stack([points[n] for n in names]) * mm_per_unit
        snapped, dist, _ = closest_points_on_surface(skin, raw)
        far = dist > snap_tolerance_mm
        if far.any():
            i = int(np.flatnonzero(far)[0])
            raise InputError(
                f"landmarks file {str(landmarks)!r}: landmark {names[i]!r} at "
                f"{points[names[i]].tolist()} (mesh units) is {dist[i]:.3g} mm from the surface "
                f"of {str(mesh_path)!r} after scaling by {mm_per_unit:g} mm/unit "
                f"(tolerance {snap_tolerance_mm:g} mm); check the point and 'units'"
            )
        result.update(zip(names, snapped))
    if vertex_ids:
        referenced = np.zeros(len(vertices), dtype=bool)
        referenced[faces.ravel()] = True
        for name, vid in vertex_ids.items():
            if vid >= len(vertices):
                raise InputError(
                    f"landmarks file {str(landmarks)!r}: vertices[{name!r}] is {vid}, out of "
                    f"range for {str(mesh_path)!r} (expected 0..{len(vertices) - 1})"
                )
            if not referenced[vid]:
                raise InputError(
                    f"landmarks file {str(landmarks)!r}: vertices[{name!r}] is {vid}, which no "
                    f"triangle of {str(mesh_path)!r} uses (expected a vertex on the surface)"
                )
            result[name] = skin.vertices[vid].copy()

    return Face(
        skin=skin,
        landmarks=result,
        skin_tone=float(skin_tone),
        source=str(mesh_path),
        params={"mm_per_unit": float(mm_per_unit)},
    )
