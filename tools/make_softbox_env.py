"""Write ``scenes/lights/softboxes.exr``: a procedural studio of softboxes as an HDR environment map.

A lat-long (equirectangular) map in Mitsuba's ``envmap`` convention: a world direction
``d`` (+y up, the face looks along +z) is at ``u = atan2(d.x, -d.z) / (2 pi)`` (mod 1),
``v = acos(d.y) / pi``, so the top row is straight up and the middle column (u = 0.5) is +z,
where the camera stands. Linear RGB radiance, float32, ZIP-compressed (through
:func:`outputs.images.write_exr`).

The studio: a dim room (a floor darker than the walls, a slightly brighter ceiling) and four
rectangular softboxes seen from the subject: a large key above and to the camera's left (the
subject's right, -x; where ``scenes/lights/studio.toml`` has its key), a dimmer fill to the
other side, a long strip overhead and a rim behind; each box slightly hotter in its centre
than at its edges, with a soft border of about a degree. Their sizes and radiances keep the
face's exposure close to the studio rig's (same key direction and about the same irradiance).

Run ``python tools/make_softbox_env.py`` (``--out`` to write elsewhere, ``--width``);
``--room`` writes the room alone, ``scenes/lights/room.exr`` (the portrait rig's surroundings,
``scenes/lights/portrait.toml``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: (name, direction toward the box from the face, up hint, half-angles (deg) across and up,
#: radiance (linear RGB) at the centre)
SOFTBOXES = (
    ("key", (-450.0, 380.0, 650.0), (0.0, 1.0, 0.0), (17.0, 17.0), (6.0, 5.8, 5.5)),
    ("fill", (600.0, 80.0, 500.0), (0.0, 1.0, 0.0), (20.0, 20.0), (1.6, 1.65, 1.75)),
    ("strip", (0.0, 1.0, 0.35), (0.0, 0.0, -1.0), (30.0, 6.0), (3.0, 3.0, 3.1)),
    ("rim", (250.0, 420.0, -600.0), (0.0, 1.0, 0.0), (10.0, 10.0), (5.0, 5.0, 5.0)),
)
#: The room: radiance of the floor, the walls at the horizon and the ceiling.
ROOM = {"floor": (0.03, 0.028, 0.026), "wall": (0.06, 0.06, 0.065), "ceiling": (0.08, 0.08, 0.085)}
EDGE_DEG = 1.0
#: A softbox's edges are this fraction of its centre's radiance.
EDGE_FALLOFF = 0.8


def directions(width: int) -> np.ndarray:
    """(h, w, 3) unit world directions of the pixel centres of a ``width`` x ``width / 2`` map."""
    h = width // 2
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(h) + 0.5) / h
    phi, theta = 2.0 * np.pi * u[None, :], np.pi * v[:, None]
    st = np.sin(theta)
    return np.stack(np.broadcast_arrays(st * np.sin(phi), np.cos(theta) + 0 * phi,
                                        -st * np.cos(phi)), axis=-1)


def _smooth(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def softbox_map(width: int = 512, boxes=SOFTBOXES) -> np.ndarray:
    """(width / 2, width, 3) float32 linear radiance of the studio (module docstring); with
    ``boxes = ()`` the room alone (``scenes/lights/room.exr``, the portrait rig's room)."""
    d = directions(width)
    y = d[..., 1]
    room = np.where((y < 0)[..., None],
                    np.asarray(ROOM["wall"]) + np.sqrt(np.clip(-y, 0.0, None))[..., None] * (np.asarray(ROOM["floor"]) - ROOM["wall"]),
                    np.asarray(ROOM["wall"]) + y[..., None] * (np.asarray(ROOM["ceiling"]) - ROOM["wall"]))
    img = room.astype(np.float64)
    for _, centre, up, (half_a, half_b), radiance in boxes:
        c = np.asarray(centre, float)
        c /= np.linalg.norm(c)
        t1 = np.cross(np.asarray(up, float), c)
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(c, t1)
        dc, d1, d2 = d @ c, d @ t1, d @ t2
        a1 = np.degrees(np.arctan2(d1, dc))
        a2 = np.degrees(np.arctan2(d2, dc))
        inside = (_smooth((half_a - np.abs(a1)) / EDGE_DEG + 0.5)
                  * _smooth((half_b - np.abs(a2)) / EDGE_DEG + 0.5) * (dc > 0))
        r2 = np.minimum((a1 / half_a) ** 2 + (a2 / half_b) ** 2, 2.0) / 2.0
        hot = 1.0 - (1.0 - EDGE_FALLOFF) * r2
        img = img * (1.0 - inside[..., None]) + inside[..., None] * hot[..., None] * np.asarray(radiance)
    return img.astype(np.float32)


def main(argv=None) -> int:
    from outputs.images import write_exr

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=ROOT / "scenes" / "lights" / "softboxes.exr")
    p.add_argument("--width", type=int, default=512)
    p.add_argument("--room", action="store_true",
                   help="the room alone, no softboxes (default --out scenes/lights/room.exr)")
    args = p.parse_args(argv)
    if args.room and args.out == ROOT / "scenes" / "lights" / "softboxes.exr":
        args.out = ROOT / "scenes" / "lights" / "room.exr"
    img = softbox_map(args.width, () if args.room else SOFTBOXES)
    write_exr(args.out, {"R": img[..., 0], "G": img[..., 1], "B": img[..., 2]},
              header={"fxgen_made_by": "tools/make_softbox_env.py",
                      "fxgen_layout": "lat-long, Mitsuba envmap convention, linear RGB"})
    print(f"{args.out}: {img.shape[1]}x{img.shape[0]}, radiance {img.min():.3f}-{img.max():.3f}, "
          f"{args.out.stat().st_size / 1024:.0f} KiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
