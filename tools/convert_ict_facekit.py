#!/usr/bin/env python3
"""Convert ICT-FaceKit (USC ICT, MIT licence) into fxgen's compact face-model file.

Usage::

    git clone https://github.com/ICT-VGL/ICT-FaceKit /tmp/ICT-FaceKit
    python tools/convert_ict_facekit.py /tmp/ICT-FaceKit/.git

reads every mesh it needs at the pinned commit :data:`COMMIT` (``git show COMMIT:path``, so the
checkout's working tree and branch do not matter) and writes ``fxgen/data/ict_facekit.npz``
plus its licence, then prints the file's SHA-256, which ``fxgen/face/ict.py`` checks on load
(update :data:`fxgen.face.ict.DATA_SHA256` when you change this script).

What the file holds (all vertex data in millimetres; the source is in centimetres):

``neutral`` (V, 3) float32
    The generic neutral mesh, every one of its 26,719 vertices in the source order, so the
    model's own vertex indices (landmarks, parts) stay valid.
``triangles`` (T, 3) int32, ``part_names``, ``part_vertices`` (P, 2), ``part_triangles`` (P, 2)
    The polygons fan-split into triangles (a quad ``abcd`` into ``abc`` and ``acd``), with each
    part's vertex and triangle range (half-open), from the model's README table.
``identity_q`` (K, V, 3) int16, ``identity_scale`` (K,) float32
    The leading :data:`IDENTITY_MODES` identity modes (mesh minus neutral), each quantized to
    int16 with its own scale: ``delta_mm = identity_q * identity_scale``.  The modes are PCA
    modes in decreasing order of variance; the rest (about 2 % of the shape variance here, see
    the printed table) are dropped to keep the file small.
``expression_q`` (E, V, 3) int16, ``expression_scale`` (E,), ``expression_names`` (E,)
    Every expression shape (the 53 ARKit-named ones and ``cheekRaiser_L/R``,
    ``PupilDilate_L/R``), quantized the same way.  Nothing is masked: a shape's small movements
    far from its region are kept (masking them makes seams).
``landmarks68`` (68,) int32
    The multi-PIE 68 landmark vertices (``vertex_indices.json``).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

#: The ICT-FaceKit commit converted (master, 2020: "Merge pull request #15 from ICT-VGL/develop").
COMMIT = "da5f95a607f5e6b37755b38d3385d7f2853732e5"
#: Leading identity modes kept.
IDENTITY_MODES = 40
CM_TO_MM = 10.0

#: The parts, by vertex and polygon range (inclusive, from the model's README).
PARTS = [
    ("face", (0, 9408), (0, 9229)),
    ("head_neck", (9409, 11247), (9230, 11143)),
    ("mouth_socket", (11248, 13293), (11144, 13225)),
    ("eye_socket_l", (13294, 13677), (13226, 13629)),
    ("eye_socket_r", (13678, 14061), (13630, 14033)),
    ("gums_tongue", (14062, 17038), (14034, 17005)),
    ("teeth", (17039, 21450), (17006, 21495)),
    ("sclera_l", (21451, 22220), (21496, 22295)),
    ("iris_l", (22221, 23020), (22296, 23093)),
    ("sclera_r", (23021, 23790), (23094, 23893)),
    ("iris_r", (23791, 24590), (23894, 24691)),
    ("lacrimal_l", (24591, 24794), (24692, 24854)),
    ("lacrimal_r", (24795, 24998), (24855, 25017)),
    ("eye_blend_l", (24999, 25022), (25018, 25032)),
    ("eye_blend_r", (25023, 25046), (25033, 25047)),
    ("eye_occlusion_l", (25047, 25198), (25048, 25175)),
    ("eye_occlusion_r", (25199, 25350), (25176, 25303)),
    ("eyelashes_l", (25351, 26034), (25304, 25843)),
    ("eyelashes_r", (26035, 26718), (25844, 26383)),
]


def _git(gitdir: Path, path: str) -> bytes:
    try:
        return subprocess.run(["git", "--git-dir", str(gitdir), "show", f"{COMMIT}:{path}"],
                              check=True, capture_output=True).stdout
    except subprocess.CalledProcessError as err:
        sys.exit(f"cannot read {path} at {COMMIT} from {gitdir}: {err.stderr.decode().strip()}")


def read_obj(text: bytes) -> tuple[np.ndarray, list[list[int]]]:
    """Vertex positions (cm) in file order and polygons (0-based vertex indices).  A part's
    polygons may use another part's vertices (the head and neck share the face's border)."""
    verts, polys = [], []
    for line in io.StringIO(text.decode()):
        if line.startswith("v "):
            verts.append(line.split()[1:4])
        elif line.startswith("f "):
            polys.append([int(tok.split("/")[0]) - 1 for tok in line.split()[1:]])
    return np.asarray(verts, dtype=np.float64), polys


def read_vertices(text: bytes) -> np.ndarray:
    rows = [line.split()[1:4] for line in io.StringIO(text.decode()) if line.startswith("v ")]
    return np.asarray(rows, dtype=np.float64)


def quantize(deltas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """int16 codes and per-shape scales: ``deltas ~= q * scale[:, None, None]``."""
    peak = np.abs(deltas).reshape(len(deltas), -1).max(axis=1)
    scale = np.where(peak > 0, peak / 32767.0, 1.0)
    q = np.rint(deltas / scale[:, None, None]).astype(np.int16)
    return q, scale.astype(np.float32)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("gitdir", type=Path, help="the .git folder of an ICT-FaceKit clone")
    ap.add_argument("--out", type=Path,
                    default=Path(__file__).resolve().parents[1] / "fxgen" / "data")
    args = ap.parse_args(argv)

    neutral_cm, polys = read_obj(_git(args.gitdir, "FaceXModel/generic_neutral_mesh.obj"))
    neutral = neutral_cm * CM_TO_MM
    config = json.loads(_git(args.gitdir, "FaceXModel/vertex_indices.json"))

    tris, part_tris = [], []
    for name, (v0, v1), (p0, p1) in PARTS:
        start = len(tris)
        for poly in polys[p0:p1 + 1]:
            tris.extend([poly[0], poly[k], poly[k + 1]] for k in range(1, len(poly) - 1))
        part_tris.append((start, len(tris)))

    names = list(config["expressions"])
    for extra in ("cheekRaiser_L", "cheekRaiser_R", "PupilDilate_L", "PupilDilate_R"):
        if extra not in names:
            names.append(extra)
    expr = np.stack([read_vertices(_git(args.gitdir, f"FaceXModel/{n}.obj")) * CM_TO_MM - neutral
                     for n in names])
    ident_all = np.stack([read_vertices(_git(args.gitdir, f"FaceXModel/identity{i:03d}.obj"))
                          * CM_TO_MM - neutral for i in range(100)])
    energy = (ident_all ** 2).reshape(100, -1).sum(axis=1)
    kept = energy[:IDENTITY_MODES].sum() / energy.sum()
    print(f"identity modes: kept {IDENTITY_MODES} of 100, {100 * kept:.2f} % of the summed "
          f"squared displacement; RMS per mode (mm): "
          + " ".join(f"{np.sqrt(e / neutral.shape[0]):.2f}" for e in energy[:12]) + " ...")
    iq, iscale = quantize(ident_all[:IDENTITY_MODES])
    eq, escale = quantize(expr)
    err = np.abs(eq * escale[:, None, None] - expr).max()
    print(f"expressions: {len(names)} shapes, largest quantization error {err:.2e} mm")

    arrays = dict(
        neutral=neutral.astype(np.float32),
        triangles=np.asarray(tris, np.int32),
        part_names=np.asarray([p[0] for p in PARTS]),
        part_vertices=np.asarray([(v0, v1 + 1) for _, (v0, v1), _ in PARTS], np.int32),
        part_triangles=np.asarray(part_tris, np.int32),
        identity_q=iq, identity_scale=iscale,
        expression_q=eq, expression_scale=escale, expression_names=np.asarray(names),
        landmarks68=np.asarray(config["idx_to_landmark_verts"], np.int32),
        source_commit=np.asarray(COMMIT),
    )
    args.out.mkdir(parents=True, exist_ok=True)
    out = args.out / "ict_facekit.npz"
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    out.write_bytes(buf.getvalue())
    (args.out / "ICT-FaceKit-LICENSE.txt").write_bytes(_git(args.gitdir, "LICENSE"))
    digest = hashlib.sha256(buf.getvalue()).hexdigest()
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB), sha256 {digest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
