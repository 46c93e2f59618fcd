"""A stimulus's images, rendered in memory: a frame in, images, AOVs and masks out.

A :class:`Renderer` holds what the images of one stimulus share (camera, lights, settings,
skin model, the Mitsuba variant) and renders frames (:class:`fxgen.frames.Frame`) with or
without their tears. It writes no files.

Pairs. Both images of a pair are rendered from scenes that differ only by the tear: the same
camera, lights, sampler, seed, spp and box filter, and the same skin BSDF (the wet-skin blend,
with the tear's wetness in one image and zero wetness in the other), loaded with
``optimize=False``. Mitsuba's samplers draw a pixel's random numbers from (seed, pixel, sample
index) alone, so a path that never meets the tear (nor its wetness) computes the same numbers
in both images, bit for bit. The difference mask says where that does not hold. The
without-tear image does not depend on the tears, so one may serve several pairs. The skin is
split for rendering by where its blend weights are constant (:mod:`render.split`): a triangle's
part depends on its own weights alone, so the triangles the tear does not wet have the same
BSDF in both images.

Masks and AOVs from the render. In the JIT variants every stimulus image is rendered through
the ``primaryaov`` integrator (:mod:`render.integrator`), which traces the tear mask's cells
and the pixel-centre ray for depth and normals inside the same ``mi.render`` (the rays
:mod:`render.masks` traced in a second pass, to the same bits) and records the samples of the
pixels whose film sums would depend on thread timing, which :func:`render_loaded` then settles
(:mod:`render.film`): an image's bits depend on its scene alone. Scalar variants trace the
masks in a second pass (:func:`render.masks.primary_aovs`).

Variance. With ``render.variance`` the integrator is wrapped in ``rgbmoment``
(:mod:`render.integrator`), which adds each pixel's first and second moments of its RGB samples
to the film without changing a bit of the image; :attr:`Image.variance` is then the per-sample
variance E[x^2] - E[x]^2 (not divided by spp). A path that never meets the tear gives the same
samples in both images, so the variance is the same there too.
"""

from __future__ import annotations

import logging
import time as _time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fxgen.errors import InputError
from fxgen.spec.scene import MASK_SUBPIXELS
from render.masks import difference_mask
from render.scene import build_shapes, render_specs, scene_dict, shape_specs, skin_parts
from render.variants import use_variant

__all__ = ["Image", "Pair", "Renderer", "per_sample_variance", "render_estimate",
           "render_image", "render_loaded"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Image:
    """One rendered image, in memory.

    Attributes
    ----------
    pixels : (h, w, 4) float32
        Linear RGBA as Mitsuba returned it (NaN or infinity possible; :attr:`rgba` has none).
    depth : (h, w) float32
        Distance along the camera's axis to what each pixel's centre sees (mm; 0 for nothing).
    normal : (h, w, 3) float32
        World-space shading normal there.
    tear_mask : (h, w) float32 or None
        Fraction of each pixel where a tear is seen directly (with-tear images).
    seconds : float
        Time spent in ``mi.render`` (and reading its image back).
    variance : (h, w, 3) float32 or None
        With ``render.variance``: the per-sample variance of each pixel's linear R, G, B
        radiance samples (see :func:`per_sample_variance`); None otherwise.
    aov_seconds : float
        Time spent after ``mi.render`` on the masks and AOVs (reading the film's sums,
        settling cut pixels; in scalar variants the second tracing pass).
    dropped_samples : int
        Samples that came out NaN or infinite and were dropped (added as 0) by ``primaryaov``.
    """

    pixels: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    tear_mask: np.ndarray | None
    seconds: float
    variance: np.ndarray | None = None
    aov_seconds: float = 0.0
    dropped_samples: int = 0

    @property
    def nonfinite(self) -> int:
        """Pixels holding NaN or infinity (written as 0)."""
        return int(np.count_nonzero(~np.all(np.isfinite(self.pixels), axis=-1)))

    @property
    def rgba(self) -> np.ndarray:
        """The pixels with NaN and infinity replaced by 0."""
        return np.nan_to_num(self.pixels, nan=0.0, posinf=0.0, neginf=0.0)


@dataclass(frozen=True, eq=False)
class Pair:
    """A with-tear image, its without-tear image, and where the two differ (to the bit)."""

    with_tear: Image
    without_tear: Image
    diff_mask: np.ndarray


def render_image(scene, settings) -> tuple[np.ndarray, float]:
    """``mi.render`` with the settings' spp and seed (always explicit: spp sticks otherwise);
    the raw (h, w, 4) float32 image and the seconds it took."""
    pixels, _, seconds = render_estimate(scene, settings)
    return pixels, seconds


def render_estimate(scene, settings) -> tuple[np.ndarray, np.ndarray | None, float]:
    """Like :func:`render_image`: (raw (h, w, 4) float32 RGBA, the per-sample variance
    (h, w, 3) float32 where the scene's integrator is ``rgbmoment``, else None, seconds)."""
    pixels, variance, seconds, _, _ = _render(scene, settings)
    return pixels, variance, seconds


def _aov_channels(scene) -> list[str]:
    """The AOV names of ``scene``'s integrator, in film order (after R, G, B, A)."""
    integrator = scene.integrator()
    return list(integrator.aov_names()) if hasattr(integrator, "aov_names") else []


#: The seed of render pass ``i`` > 0 is the settings' seed plus ``i`` times this (mod 2^32):
#: the passes draw other random numbers than pass 0 (which keeps the settings' seed, so a
#: render in one pass is what it always was) and than each other.
PASS_SEED_STEP = 0x9E3779B9


def pass_seed(seed: int, index: int) -> int:
    """The sampler seed of render pass ``index`` (see :data:`PASS_SEED_STEP`)."""
    return (int(seed) + int(index) * PASS_SEED_STEP) % 2**32


def _render_pass(scene, spp: int, seed: int):
    """One ``mi.render``: (the developed film (h, w, 4 + AOVs) float32 with its cut pixels
    settled, the raw film where the integrator records primary AOVs, seconds)."""
    import mitsuba as mi

    from render import film
    from render.integrator import MOMENT_AOVS, PRIMARY_AOVS

    integrator = scene.integrator()
    if hasattr(integrator, "prepare"):  # primaryaov: its buffers, before the render
        integrator.prepare(scene, spp)
    start = _time.perf_counter()
    img = mi.render(scene, spp=spp, seed=seed)
    arr = np.array(img, dtype=np.float32)
    seconds = _time.perf_counter() - start
    names = _aov_channels(scene)
    if arr.shape[-1] != 4 + len(names):
        raise RuntimeError(f"expected RGBA + {len(names)} AOVs ({', '.join(names)}), got "
                           f"{arr.shape[-1]} channels")
    moments = [f"nested.{n}" if f"nested.{n}" in names else n for n in MOMENT_AOVS]
    at = 4 + names.index(moments[0]) if moments[0] in names else None
    raw = None
    if PRIMARY_AOVS[0] in names:
        if getattr(integrator, "straddle", None) is not None:
            samples = np.stack([np.array(b, np.float32) for b in integrator.straddle], axis=-1)
            film.settle(arr, samples, integrator.layout, moments_at=at)
        raw = np.array(scene.sensors()[0].film().bitmap(raw=True), dtype=np.float32)
    return arr, raw, seconds, at


def _render(scene, settings):
    """``mi.render`` at the settings' spp and seed, in passes where one would trace more than
    :data:`fxgen.spec.scene.MAX_LANES_PER_PASS` samples (:attr:`RenderSettings.passes`): (RGBA,
    variance or None, seconds, the developed film (h, w, 4 + AOVs) float32 with its cut pixels
    settled, the first pass's raw film where the integrator records primary AOVs).

    Passes. Pass ``i`` renders its share of the samples with its own seed (:func:`pass_seed`);
    the film is the passes' films weighted by their samples (float64, rounded to float32 once),
    the moments likewise; the primary AOVs (tear mask, depth, normals: whole values, not
    estimates) come from the first pass. The split depends on the spp, the film's size and the
    sampler alone, so both images of a pair take the same passes with the same seeds: a pixel
    whose samples never meet the tear is the same in both, and a rerun gives the same bits.
    """
    from render.integrator import MOMENT_AOVS, PRIMARY_AOVS

    passes = settings.passes
    if len(passes) == 1:
        arr, raw, seconds, at = _render_pass(scene, settings.spp, settings.seed)
    else:
        log.info("%d spp over %d pixels: %d render passes (%s spp)", settings.spp,
                 settings.pixels, len(passes), ", ".join(str(n) for n in passes))
        total = None
        seconds = 0.0
        names = _aov_channels(scene)
        dropped_at = (5 + names.index(PRIMARY_AOVS[0]) + 8) if PRIMARY_AOVS[0] in names else None
        for i, n in enumerate(passes):
            arr_i, raw_i, s_i, at = _render_pass(scene, n, pass_seed(settings.seed, i))
            seconds += s_i
            if i == 0:
                first, raw = arr_i, raw_i
                total = arr_i.astype(np.float64) * n
            else:
                total += arr_i.astype(np.float64) * n
                if dropped_at is not None:  # the dropped samples' count is a sum over passes
                    raw[..., dropped_at] += raw_i[..., dropped_at]
        arr = (total / settings.spp).astype(np.float32)
        if PRIMARY_AOVS[0] in names:  # whole values from the first pass, not averages
            k = 4 + names.index(PRIMARY_AOVS[0])
            arr[..., k:] = first[..., k:]
            if at is not None and at > k:  # moments sit after the primary AOVs: averaged
                arr[..., at:at + len(MOMENT_AOVS)] = (
                    total[..., at:at + len(MOMENT_AOVS)] / settings.spp).astype(np.float32)
    variance = None
    if at is not None:
        n = len(MOMENT_AOVS) // 2
        variance = per_sample_variance(arr[..., at:at + n], arr[..., at + n:at + 2 * n])
    return np.ascontiguousarray(arr[..., :4]), variance, seconds, arr, raw


def render_loaded(scene, settings, *, with_tear: bool) -> Image:
    """One stimulus image of a loaded scene: its pixels and variance (:func:`render_estimate`),
    and its tear mask (with-tear images), depth and normals: from the render's own AOVs where
    its integrator is ``primaryaov``, else by a second tracing pass
    (:func:`render.masks.primary_aovs`)."""
    from render.integrator import PRIMARY_AOVS

    pixels, variance, seconds, _, raw = _render(scene, settings)
    start = _time.perf_counter()
    names = _aov_channels(scene)
    if PRIMARY_AOVS[0] not in names:
        from render.masks import primary_aovs, tear_shapes_of

        aovs = primary_aovs(scene, tear_shapes_of(scene) if with_tear else [],
                            subpixels=MASK_SUBPIXELS if with_tear else 1)
        return Image(pixels, aovs.depth, aovs.normal, aovs.tear_mask if with_tear else None,
                     seconds, variance, _time.perf_counter() - start)
    # The film's raw sums (of the first pass): R, G, B, A, the weight, then the AOVs. Each
    # primary AOV is written by one sample of its pixel (or is a whole count): its sum is the
    # value itself.
    k = 5 + names.index(PRIMARY_AOVS[0])
    h, w = raw.shape[:2]
    cells = raw[..., k]
    hit = raw[..., k + 1].reshape(-1) > 0.0
    point = raw[..., k + 2:k + 5].reshape(-1, 3).astype(np.float64)
    normal = raw[..., k + 5:k + 8].reshape(-1, 3).astype(np.float64)
    mask = None
    if with_tear:
        n = scene.integrator().subpixels
        mask = (cells.astype(np.float64) / (n * n)).astype(np.float32)
    from render.masks import _camera

    origin, forward = _camera(scene.sensors()[0])
    hit_point = np.where(hit[:, None], point, 0.0)
    depth = np.where(hit, (hit_point - origin) @ forward, 0.0)
    normal = np.where(hit[:, None], normal, 0.0)
    dropped = int(raw[..., k + 8].astype(np.float64).sum())
    return Image(pixels, depth.reshape(h, w).astype(np.float32),
                 normal.reshape(h, w, 3).astype(np.float32), mask, seconds, variance,
                 _time.perf_counter() - start, dropped)


def per_sample_variance(m1: np.ndarray, m2: np.ndarray) -> np.ndarray:
    """E[x^2] - E[x]^2 from the first and second moments ``m1``, ``m2`` (float32, any shape),
    in float64, as float32.

    Never negative (cancellation in float can take it slightly below 0: clamped to 0) and
    never NaN: where a moment is NaN (a NaN sample, written as 0 in the image) it is 0, where
    the second moment overflowed it is the largest float32. Its rounding error is about
    1e-7 times ``m2`` (float32 moments): a variance far below that of a bright pixel is noise.
    """
    var = np.asarray(m2, np.float64) - np.square(np.asarray(m1, np.float64))
    var = np.nan_to_num(var, nan=0.0, posinf=np.finfo(np.float32).max, neginf=0.0)
    return np.clip(var, 0.0, np.finfo(np.float32).max).astype(np.float32)


@lru_cache(maxsize=16)
def _decode_environment_map(path: str, sha256: str | None) -> str | None:
    """Why the image at ``path`` cannot be read by Mitsuba (decoded whole), or None."""
    import mitsuba as mi

    try:
        mi.Bitmap(path)
    except RuntimeError as err:
        return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return None


def check_environment_map(stim) -> None:
    """:class:`InputError` naming the key and file where the stimulus's environment map does not
    decode to the end (a file truncated after a valid header passes the spec's check of its
    first bytes, then fails inside Mitsuba's loader); decoded once per file and content."""
    env = stim.lights.environment
    if env is None or env.kind != "envmap":
        return
    sha = ((stim.full.get("lights") or {}).get("environment") or {}).get("sha256")
    why = _decode_environment_map(str(env.filename), sha)
    if why:
        raise InputError(f"{stim.source}: key 'lights.environment.filename': {env.filename} does "
                         f"not decode as an image ({why}); expected a whole OpenEXR or Radiance "
                         "HDR file")


class Renderer:
    """Renders the images of one stimulus (:class:`fxgen.spec.ResolvedStimulus`) frame by frame.

    ``variant`` (default: the stimulus's settings) is chosen and set once, here, before anything
    renders; an unknown or unusable one is an :class:`InputError`.
    """

    def __init__(self, stim, *, variant: str | None = None, pairs: bool = True):
        self.stim = stim
        self.settings = stim.settings
        if pairs and self.settings.rfilter != "box":
            raise InputError(
                f"{stim.source}: key 'render.rfilter': pairs need 'box' (got "
                f"{self.settings.rfilter!r}): other filters splat across pixels in an order that "
                "varies with threads")
        self.choice = use_variant(variant or self.settings.variant)
        check_environment_map(stim)
        if self.settings.variance:
            from render.integrator import moments_supported

            why = moments_supported()
            if why:
                raise InputError(f"{stim.source}: key 'render.variance': {why}")

    @property
    def integrator(self) -> str:
        """The integrator that renders in the chosen variant (``tearpath`` is ``path`` in a
        scalar variant)."""
        from render.integrator import resolve_integrator

        return resolve_integrator(self.settings.integrator)

    def shape_specs(self, frame, *, with_tear: bool):
        """The meshes of one image: the tears and their wetness only ``with_tear``; the
        face's lid menisci in both (a side's ``pool`` tear replaces its own with the tear).

        The wet-skin BSDF is used in both images of a stimulus that has tears (zero wetness in
        the without-tear one). Split for rendering (:mod:`render.split`), every triangle the
        tear does not wet falls in the same part, with the same BSDF, in both images, so the
        skin's code path and random-number use are the same in both there.
        """
        has_tears = bool(self.stim.tears)
        return shape_specs(
            frame.face,
            tears=frame.tears if with_tear else (),
            wetness=frame.wetness if (with_tear and has_tears) else None,
            wet=has_tears,
            skin_model=self.stim.spec.skin_model,
            tear_absorption=self.stim.spec.tear_absorption_per_mm,
            menisci=frame.lid_menisci(with_tear),
        )

    def hair_specs(self, frame, *, with_tear: bool = False):
        """The hair curves of one image (:func:`render.hair.hair_specs`): the same in both
        images of a pair, but for the lower lashes of an eye whose ``pool`` tear floods its lid
        margin, wet and clumped in the with-tear image (:func:`render.hair.wet_lash_specs`);
        none for a face without hair."""
        from render.hair import hair_specs, wet_lash_specs

        specs = hair_specs(frame.face)
        if with_tear and frame.pool_sides:
            specs = wet_lash_specs(specs, frame.face, frame.pool_sides)
        return specs

    def scene_dict(self, frame, *, with_tear: bool = True, moments: bool | None = None,
                   aovs: bool = False) -> dict:
        """The Mitsuba scene dict of one image (meshes built through the mesh adapter, the skin
        split by :func:`render.scene.render_specs`, hair curves through :mod:`render.hair`).
        ``moments`` (default: ``render.variance``) wraps the integrator for the variance image,
        ``aovs`` (in JIT variants) in ``primaryaov`` for the mask, depth and normals from the
        render (see the module text)."""
        return self.scene_and_skin(frame, with_tear=with_tear, moments=moments, aovs=aovs)[0]

    def scene_and_skin(self, frame, *, with_tear: bool = True, moments: bool | None = None,
                       aovs: bool = False):
        """(:meth:`scene_dict`, the skin's parts in it as a :class:`render.split.SplitMesh`),
        for a scene whose skin is written in place later (:mod:`render.live`,
        :mod:`render.animate`)."""
        from render.hair import build_hair_shapes

        specs = self.shape_specs(frame, with_tear=with_tear)
        skin = skin_parts(next(s for s in specs if s.key == "skin"))
        shapes = build_shapes(render_specs(specs, skin))
        shapes.update(build_hair_shapes(self.hair_specs(frame, with_tear=with_tear)))
        moments = self.settings.variance if moments is None else bool(moments)
        return scene_dict(self.stim.camera, self.stim.lights, self.settings, shapes,
                          moments=moments, aovs=aovs and not self.scalar), skin

    @property
    def scalar(self) -> bool:
        """Whether the chosen variant is a scalar one (masks by a second pass there)."""
        return self.choice.variant.startswith("scalar")

    def render(self, frame, *, with_tear: bool) -> Image:
        """One image of ``frame`` from a freshly loaded scene: with its tears (and their mask)
        or without (and with its variance where ``render.variance`` is on). The same bits as
        the image of a scene brought to ``frame`` in place (:mod:`render.live`)."""
        from render.live import LiveScene

        live = LiveScene(self, frame, with_tear)
        try:
            return live.render()
        finally:
            live.close()

    def pair(self, frame, without_tear: Image | None = None) -> Pair:
        """The pair at ``frame``: the with-tear image, the without-tear one (rendered unless
        given, when another pair has it already), and their difference mask."""
        with_tear = self.render(frame, with_tear=True)
        if without_tear is None:
            without_tear = self.render(frame, with_tear=False)
        return Pair(with_tear, without_tear, difference_mask(with_tear.pixels, without_tear.pixels))
