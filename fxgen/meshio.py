"""Writing faces to mesh files: PLY, OBJ, GLB, with a landmarks file beside them.

The mesh and its landmarks file are written together or not at all. The skin keeps its vertex
order in every format. PLY holds one mesh, so a PLY gets the skin alone; OBJ and GLB hold the
skin and every part as named objects. The landmarks file (``<stem>.landmarks.json``, millimetres)
is the format :func:`fxgen.face.load_face` reads, so an exported head loads back as it was.
"""

from __future__ import annotations

import json
from pathlib import Path

import trimesh

from fxgen.errors import InputError
from fxgen.fileio import staged_dir

MESH_FORMATS: tuple[str, ...] = (".ply", ".obj", ".glb")


def landmarks_path(path: Path) -> Path:
    """Where the landmarks file for the mesh file ``path`` goes."""
    path = Path(path)
    return path.with_name(path.stem + ".landmarks.json")


def write_face(face, path: Path) -> list[Path]:
    """Write ``face`` to ``path`` (.ply, .obj or .glb) and its landmarks beside it.

    Returns the paths written.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in MESH_FORMATS:
        raise InputError(
            f"{path}: unsupported mesh format {ext or '(none)'!r}; valid: {', '.join(MESH_FORMATS)}"
        )
    if ext == ".ply":
        data = trimesh.exchange.ply.export_ply(face.skin, encoding="binary", include_attributes=False)
    else:
        sc = trimesh.Scene()
        sc.add_geometry(face.skin, node_name="skin", geom_name="skin")
        for name, part in face.parts.items():
            sc.add_geometry(part.mesh, node_name=name, geom_name=name)
        data = sc.export(file_type=ext[1:])
    if isinstance(data, str):
        data = data.encode()
    lm_path = landmarks_path(path)
    payload = {"units": "mm", "points": {k: [float(x) for x in v] for k, v in face.landmarks.items()}}
    with staged_dir(path.parent) as stage:  # both files, or neither
        (stage / path.name).write_bytes(data)
        (stage / lm_path.name).write_text(json.dumps(payload, indent=2) + "\n")
    return [path, lm_path]
