"""Animations: frame sequences of a stimulus, updating the scene in place between frames.

Update strategy (``mode="inplace"``, the default). The scene is loaded once. Each frame writes
the skin's new vertex positions, normals and wetness, and each tear's new vertices, faces and
normals, through ``mi.traverse(scene)`` (:func:`render.mesh_adapter.set_scene_geometry`) and one
``params.update()``, which rebuilds the BVH and never recompiles the render kernel. Mitsuba 3.9.1
accepts a *different* vertex and face count through these parameters (measured: a mesh grown
from 162 to 642 vertices and back renders right), so a growing tear is updated in place too.
Only when the *set* of tears changes (a tear appears, or a drop falls out of existence) is the
scene rebuilt, with ``mi.load_dict``. ``mode="rebuild"`` rebuilds every frame (for comparison).
"""

from __future__ import annotations

import gc
import json
import logging
import resource
import time as _time
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fxgen.fileio import atomic_path

log = logging.getLogger(__name__)

MODES = ("inplace", "rebuild")


def rss_mb() -> float:
    """This process's resident set size now, in MiB (Linux ``/proc/self/statm``)."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return pages * resource.getpagesize() / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@dataclass
class FrameStats:
    """Seconds one frame spent in each stage, and the process's memory after it.

    ``geometry_s``: building the frame's face and tears (fxgen); ``check_s``: the tear-in-skin
    check; ``upload_s``: copying arrays into Mitsuba's buffers (or building the scene dict);
    ``update_s``: Mitsuba bringing the scene up to date (``params.update()``'s BVH rebuild, or
    ``mi.load_dict``); ``render_s``: ``mi.render`` and reading the image back; ``write_s``:
    encoding the frame and handing it to the movie and the PNG writer (which compresses and
    writes on a second thread, alongside the next frame).
    """

    time: float
    geometry_s: float
    check_s: float
    upload_s: float
    update_s: float
    render_s: float
    write_s: float
    rebuilt: bool
    rss_mb: float

    @property
    def total_s(self) -> float:
        return (self.geometry_s + self.check_s + self.upload_s + self.update_s + self.render_s
                + self.write_s)

    @property
    def mitsuba_s(self) -> float:
        """Time inside Mitsuba: the scene update and the render."""
        return self.update_s + self.render_s

    @property
    def harness_s(self) -> float:
        """Everything that is not Mitsuba's own work."""
        return self.total_s - self.mitsuba_s


@dataclass
class AnimationResult:
    out_dir: Path
    frames: list = field(default_factory=list)
    stats: list = field(default_factory=list)
    movie: Path | None = None
    gif: Path | None = None
    rebuilds: int = 0


def frame_times(stim, frames: int | None = None, fps: float = 25.0) -> list[float]:
    """The spec's times, or ``frames`` times at ``fps`` from its first time."""
    if frames is None:
        return [float(t) for t in stim.spec.times]
    t0 = float(stim.spec.times[0])
    return [t0 + i / fps for i in range(int(frames))]


class InPlaceScene:
    """A loaded scene whose meshes are updated in place from frame geometry."""

    def __init__(self, stim, geo, *, with_tear: bool = True, scene_dict: dict | None = None):
        from render.scene import load_scene
        from render.stimulus import stimulus_scene_dict

        self.stim = stim
        self.with_tear = with_tear
        if scene_dict is None:
            scene_dict = stimulus_scene_dict(stim, geo, with_tear=with_tear)
        self.scene = load_scene(scene_dict)
        self.params = None
        self.tear_names = self._names(geo)
        self.has_wetness = bool(stim.tears)

    def _names(self, geo):
        return tuple(name for name, _ in geo.tears) if self.with_tear else ()

    def update(self, geo) -> bool:
        """Bring the scene to ``geo``; True if it had to be rebuilt (the set of tears changed).

        Afterwards ``upload_s`` and ``update_s`` hold the seconds spent copying the arrays and in
        ``params.update()`` (for a rebuild: all of it in ``update_s``).
        """
        import mitsuba as mi

        from render.mesh_adapter import set_scene_geometry
        from render.scene import tear_key

        start = _time.perf_counter()
        if self._names(geo) != self.tear_names:
            self.__init__(self.stim, geo, with_tear=self.with_tear)
            self.upload_s, self.update_s = 0.0, _time.perf_counter() - start
            return True
        if self.params is None:
            self.params = mi.traverse(self.scene)
        skin = geo.face.skin
        attrs = {"vertex_wetness": np.clip(geo.wetness, 0, 1)} if (self.has_wetness and self.with_tear) else None
        # No normals: Mitsuba recomputes them (area-weighted, in drjit) whenever positions
        # change, measured equal to trimesh's to 1.5e-7 and far faster than trimesh here.
        set_scene_geometry(self.params, "skin", skin.vertices, attributes=attrs, update=False)
        for name, mesh in (geo.tears if self.with_tear else ()):
            set_scene_geometry(self.params, tear_key(name), mesh.vertices, mesh.faces,
                               mesh.vertex_normals, update=False)
        mid = _time.perf_counter()
        self.params.update()
        self.upload_s, self.update_s = mid - start, _time.perf_counter() - mid
        return False


def write_movie(frames, path: Path, fps: float) -> Path | None:
    """MP4 (H.264 via imageio-ffmpeg, if installed) or GIF (pillow), by ``path``'s suffix.

    ``frames``: any iterable of (h, w, 3) uint8 images; an MP4 is written frame by frame, so a
    generator (e.g. reading frames back from disk) keeps only one frame in memory.
    """
    import imageio.v3 as iio

    path = Path(path)
    if path.suffix == ".gif":
        with atomic_path(path) as tmp:
            iio.imwrite(tmp, np.stack(list(frames)), extension=".gif", duration=1000.0 / fps, loop=0)
        return path
    if not _has_ffmpeg():
        log.warning("imageio-ffmpeg is not installed: no %s (pip install imageio-ffmpeg)", path.name)
        return None
    with atomic_path(path) as tmp, _mp4_writer(tmp, fps) as append:
        for f in frames:
            append(f)
    return path


def _has_ffmpeg() -> bool:
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


@contextmanager
def _mp4_writer(path: Path, fps: float):
    """An ``append(frame)`` that streams (h, w, 3) uint8 frames into an H.264 MP4 at ``path``."""
    import imageio.v2 as iio2

    w = iio2.get_writer(str(path), format="FFMPEG", fps=fps, codec="libx264", quality=8,
                        macro_block_size=2, pixelformat="yuv420p")
    try:
        yield lambda f: w.append_data(np.ascontiguousarray(f[..., :3]))
    finally:
        w.close()


def _display_8bit(srgb: np.ndarray) -> np.ndarray:
    return srgb if srgb.dtype == np.uint8 else np.round(srgb / 257.0).astype(np.uint8)


def _render_frames(stim, source, times, mode, settings, out_dir, res, on_frame, *, write_frames):
    """The frame loop of :func:`render_animation` (its statistics go into ``res.stats``);
    ``on_frame`` (or None) receives each frame's display image.

    Only the PNG's compression and writing run on a second thread, while the next frame is
    built (one write in flight; its errors re-raised here). Moving the tear check and the
    encoding there too was measured slower on 2 cores: they compete with the render.
    """
    from render import imageio
    from render.stimulus import check_tears_outside_skin, render_image

    live = None  # the in-place scene
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="fxgen-png") as writer:
        pending = None
        for i, t in enumerate(times):
            s0 = _time.perf_counter()
            geo = source.at(t)
            s1 = _time.perf_counter()
            # A user's tear meshes are checked every frame (the skin moves under them); the
            # tears fxgen's models build on each frame's skin are outside it by construction
            # (their tests say so), checked on the first frame only.
            check_tears_outside_skin(geo.face, [(n, m) for n, m in geo.tears
                                                if i == 0 or n not in geo.generated])
            s2 = _time.perf_counter()
            live, scene, upload_s, update_s, rebuilt = _update_scene(stim, geo, mode, live)
            res.rebuilds += int(rebuilt)
            img, render_s = render_image(scene, settings)
            s4 = _time.perf_counter()
            if on_frame is not None or write_frames:
                # encode_srgb maps NaN to 0 (none should occur; render_stimulus counts them).
                srgb = imageio.encode_srgb(imageio.composite(img, settings.background),
                                           exposure_ev=settings.exposure_ev, bits=settings.png_bits)
                if on_frame is not None:
                    on_frame(_display_8bit(srgb))
                if write_frames:
                    path = out_dir / "frames" / f"frame_{i:04d}.png"
                    if pending is not None:
                        pending.result()
                    pending = writer.submit(imageio.write_encoded_png, path, srgb, compress_level=1)
                    res.frames.append(path)
            del scene, geo
            gc.collect()  # this frame's garbage (see render_animation)
            if rebuilt and mode == "inplace":
                gc.freeze()  # the scene just loaded lives on: keep it out of every later collection
            res.stats.append(FrameStats(t, s1 - s0, s2 - s1, upload_s, update_s, render_s,
                                        _time.perf_counter() - s4, rebuilt, rss_mb()))
        if pending is not None:
            pending.result()


def _update_scene(stim, geo, mode, live):
    """The scene for ``geo``: (live scene, scene, upload seconds, update seconds, rebuilt)."""
    from render.scene import load_scene
    from render.stimulus import stimulus_scene_dict

    if mode == "rebuild" or live is None:
        s2 = _time.perf_counter()
        scene_dict = stimulus_scene_dict(stim, geo, with_tear=True)
        s3 = _time.perf_counter()
        if mode == "rebuild":
            live, scene = None, load_scene(scene_dict)
        else:
            live = InPlaceScene(stim, geo, scene_dict=scene_dict)
            scene = live.scene
        return live, scene, s3 - s2, _time.perf_counter() - s3, True
    rebuilt = live.update(geo)
    return live, live.scene, live.upload_s, live.update_s, rebuilt


def render_animation(stim, out_dir, *, times=None, mode: str = "inplace", fps: float = 25.0,
                     write_frames: bool = True, movie: bool = True, source=None,
                     variant: str | None = None) -> AnimationResult:
    """Render ``stim`` at ``times`` (default its own) into ``out_dir``.

    Writes ``frames/frame_NNNN.png`` (display sRGB), ``animation.gif`` (and ``animation.mp4``
    where imageio-ffmpeg is installed) and ``animation.json`` with per-frame timings and RSS.
    ``source`` may be any object with ``at(time) -> FrameGeometry`` (default: the stimulus's).
    """
    from render.stimulus import GeometrySource
    from render.variants import use_variant

    if mode not in MODES:
        from fxgen.errors import InputError

        raise InputError(f"unknown animation mode {mode!r}; valid: {', '.join(MODES)}")
    choice = use_variant(variant or stim.settings.variant)
    settings = stim.settings
    source = source or GeometrySource(stim)
    times = [float(t) for t in (stim.spec.times if times is None else times)]
    out_dir = Path(out_dir)
    res = AnimationResult(out_dir)
    # Memory stays flat however many frames: the MP4 is streamed as frames arrive and the GIF
    # is made afterwards from the frames on disk (kept in memory only without write_frames).
    kept = []
    with ExitStack() as stack:
        appends = []  # where each frame's display image goes
        if movie:
            if not write_frames:
                appends.append(kept.append)
            if _has_ffmpeg():
                mp4_tmp = stack.enter_context(atomic_path(out_dir / "animation.mp4"))
                appends.append(stack.enter_context(_mp4_writer(mp4_tmp, fps)))
        on_frame = (lambda frame: [append(frame) for append in appends]) if appends else None
        # Each frame's meshes (trimesh objects refer to themselves through their caches) are
        # reference cycles that only a full collection frees, and full collections are rare
        # in a process this size: memory would creep up by a few MiB every 100 frames. So the
        # objects alive before the loop are frozen out of the collector and each frame ends
        # with a collection, which then costs well under a millisecond.
        gc.collect()
        gc.freeze()
        try:
            _render_frames(stim, source, times, mode, settings, out_dir, res, on_frame,
                           write_frames=write_frames)
        finally:
            gc.unfreeze()
    if movie and res.stats:
        res.movie = out_dir / "animation.mp4" if _has_ffmpeg() else None
        if res.movie is None:
            log.warning("imageio-ffmpeg is not installed: no animation.mp4 (pip install imageio-ffmpeg)")
        if write_frames:
            from render.imageio import read_png

            frames = (_display_8bit(read_png(f)) for f in res.frames)
        else:
            frames = kept
        res.gif = write_movie(frames, out_dir / "animation.gif", fps)
    info = {
        "stimulus_id": stim.id, "variant": choice.variant, "mode": mode, "fps": fps,
        "rebuilds": res.rebuilds, "spec": stim.full,
        "frames": [{**s.__dict__, "total_s": s.total_s, "mitsuba_s": s.mitsuba_s,
                    "harness_s": s.harness_s} for s in res.stats],
    }
    with atomic_path(out_dir / "animation.json") as tmp:
        tmp.write_text(json.dumps(info, indent=1))
    return res
