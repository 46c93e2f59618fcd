"""``fxgen preview``: a face rendered frontal and three-quarter with a studio light rig."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fxgen import __version__
from render import imageio, presets, scene
from render.variants import VariantChoice, use_variant

log = logging.getLogger(__name__)

DEFAULT_VIEWS = ("frontal", "three_quarter")


@dataclass(frozen=True)
class RenderedView:
    """One rendered view: its files and how it was made."""

    view: str
    exr: Path
    png: Path
    seconds: float


def render_preview(
    face,
    out_dir: Path,
    *,
    views=DEFAULT_VIEWS,
    lights: str = "studio",
    settings: str = "preview",
    resolution: tuple[int, int] | None = None,
    spp: int | None = None,
    variant: str | None = None,
    tears=(),
    wetness=None,
) -> tuple[VariantChoice, list[RenderedView]]:
    """Render ``face`` from each camera preset in ``views`` to ``out_dir/<view>.{exr,png}``.

    ``tears`` are ``(name, trimesh.Trimesh)`` water shells and ``wetness`` the skin's
    per-vertex wetness (see :func:`fxgen.tears.tear_meshes` and :func:`fxgen.tears.skin_wetness`).
    """
    cams = {v: presets.load_preset("cameras", v) for v in views}
    rig = presets.load_preset("lights", lights)
    cfg = presets.load_preset("render", settings)
    overrides = {}
    if resolution is not None:
        overrides["resolution"] = tuple(resolution)
    if spp is not None:
        overrides["spp"] = spp
    if variant is not None:
        overrides["variant"] = variant
    if overrides:
        cfg = presets.RenderSettings.model_validate({**cfg.model_dump(), **overrides})
    choice = use_variant(cfg.variant)
    import mitsuba as mi

    shapes = scene.face_shapes(face, tears=tears, wetness=wetness)
    out_dir = Path(out_dir)
    done = []
    for view, cam in cams.items():
        spec = {
            "camera": {"preset": view, **cam.model_dump()},
            "lights": {"preset": lights, **rig.model_dump()},
            "render": cfg.model_dump(),
            "face": {"source": face.source, "skin_tone": face.skin_tone, **dict(face.params)},
            "tears": {name: [len(m.vertices), len(m.faces)] for name, m in tears},
        }
        sc = scene.load_scene(scene.scene_dict(cam, rig, cfg, shapes))
        start = time.perf_counter()
        img = np.array(mi.render(sc, spp=cfg.spp, seed=cfg.seed))
        seconds = time.perf_counter() - start
        img = np.nan_to_num(img, nan=0.0, posinf=0.0, neginf=0.0)
        header = {
            "fxgen_spec": json.dumps(spec, sort_keys=True),
            "fxgen_version": __version__,
            "mitsuba_version": mi.__version__,
            "variant": choice.variant,
            "seed": str(cfg.seed),
            "spp": str(cfg.spp),
        }
        channels = {"R": img[..., 0], "G": img[..., 1], "B": img[..., 2], "A": img[..., 3]}
        exr = imageio.write_exr(out_dir / f"{view}.exr", channels, header)
        png = imageio.write_png(
            out_dir / f"{view}.png", imageio.composite(img, cfg.background),
            exposure_ev=cfg.exposure_ev, bits=cfg.png_bits,
        )
        log.info("rendered %s in %.1f s", view, seconds)
        done.append(RenderedView(view, exr, png, seconds))
    return choice, done
