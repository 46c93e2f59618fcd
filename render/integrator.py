"""``tearpath``: a path tracer whose shadow rays see through tears.

Why. Tears are closed water shells with a smooth ``dielectric`` boundary. Mitsuba's ``path``
integrator cannot connect a shadow ray through a smooth dielectric (the refracted direction
to a light is a measure-zero event), so the skin under a shedding tear, and the iris under the
cornea, are lit only by paths that happen to refract into a light: at 64 spp the skin under a
0.25 mm film is speckled where the rest of the face is smooth.

What it does. The same unidirectional path tracer (next-event estimation with multiple
importance sampling, Russian roulette), except that a shadow ray which meets a surface whose
BSDF transmits only specularly (water, the cornea) passes through it, unbent, weighted by the
Fresnel transmittance ``1 - F(|cos|)`` of that interface (IOR ``shadow_ior``), up to
``shadow_interfaces`` interfaces. For a thin film on the skin this is the exact answer for a
flat slab (the light's direction outside a parallel slab is unchanged and the transmittance
is the same on both sides); for a drop it leaves out the focusing of light (caustics). Light
that a path reaches through such a surface after a rough bounce is then not counted again
(those paths are what the see-through shadow rays stand for), and the shadow ray's sample
takes the whole weight there. Everything seen *directly* through water (refraction and
reflection from the camera) is traced exactly, as ``path`` does.

Paths that never meet a tear do exactly what they would with ``path`` (same decisions, same
random numbers used in the same order in both images of a pair), so pairs stay identical to
the bit outside the tear's influence.

Which light next-event estimation samples: Mitsuba's choice by the emitters'
``sampling_weight`` (``emitter_selection = "scene"``), or, with ``"local"``, by each light's
estimated irradiance at the shading point itself (:func:`_local_probs`; the notes above it).
Both are unbiased; the local choice depends only on the vertex, so a pair's two images still
make the same choices wherever the tear is not.

Only for the JIT variants (``llvm_*``, ``cuda_*``): in a scalar variant the Python loop would
run once per ray; :func:`resolve_integrator` falls back to ``path`` there.

This module also holds ``rgbmoment`` (:func:`_moment_class`), which wraps any integrator and
adds the first and second moments of each pixel's RGB samples, for the variance image
(``render.variance``), and ``primaryaov`` (:func:`_primary_class`), which wraps the integrator
of every stimulus image: the tear mask, depth and normals traced in the same render, and the
pixels whose film sum would depend on thread timing recorded sample by sample (module
:mod:`render.film`).
"""

from __future__ import annotations

import logging
import math

import drjit as dr  # module globals: dr.syntax recompiles the methods below against them
import mitsuba as mi
import numpy as np

from fxgen.constants import WATER_IOR

log = logging.getLogger(__name__)

NAME = "tearpath"
#: The integrator that adds per-pixel moments to another's image (:func:`_moment_class`).
MOMENT_NAME = "rgbmoment"
#: Its AOV channels, in the film after R, G, B, A: the first and the second moment of each
#: linear RGB channel over a pixel's samples (with the box filter: their plain means).
MOMENT_AOVS = ("m1.R", "m1.G", "m1.B", "m2.R", "m2.G", "m2.B")
#: The integrator that adds the primary-ray AOVs of a stimulus image (:func:`_primary_class`).
PRIMARY_NAME = "primaryaov"
#: Its AOV channels, last in the film: how many of a pixel's n x n tear-mask cells see a tear
#: first, whether the ray through the pixel's centre hits anything, and where (world mm) and
#: with which shading normal. Read from the film's *raw* sums (``film.bitmap(raw=True)``):
#: only one sample of each pixel writes a nonzero value, so each sum is that value exactly.
PRIMARY_AOVS = ("fx.tear_cells", "fx.hit", "fx.P.X", "fx.P.Y", "fx.P.Z", "fx.N.X", "fx.N.Y",
                "fx.N.Z", "fx.dropped")
#: The channels of an RGBA film before its AOVs: R, G, B, A and the weight.
FILM_BASE_CHANNELS = 5
#: An AOV ``primaryaov`` adds (always 0) where its film would otherwise have a power-of-two
#: channel count: Mitsuba's ImageBlock then adds a sample's channels as one packet, in another
#: order, and the image's bits change (measured with 8 channels, see :func:`_moment_class`).
PRIMARY_PAD = "fx.pad"
_registered: set[str] = set()  # variants they are registered in
#: The render's fixed cost cut: the tear mask's cells traced only where a tear can be
#: (:func:`tear_pixel_box`), each loop's body traced once (``TearPathIntegrator.sample``), the
#: BSDF called once a vertex for its value and its next direction. False: as before those cuts,
#: for the earlier rows of ``fxgen bench noise`` (the images are the same to the bit).
FIXED_COST_CUTS = True
#: Shadow rays cut: none where the BSDF sends no light towards the light sample (a light below
#: the surface's horizon: the term adds 0 whatever the ray meets), and each records the least
#: of a hit (position, geometric normal, shape) instead of the whole shading record. False: as
#: before, for the earlier rows of ``fxgen bench noise`` (the images are the same to the bit).
SHADOW_CUTS = True


def _power_of_two(n: int) -> bool:
    return n > 0 and n & (n - 1) == 0


def register() -> None:
    """Make ``{"type": "tearpath"}`` and ``{"type": "rgbmoment"}`` loadable (once per process,
    after the variant is set)."""
    if mi.variant() in _registered:
        return
    mi.register_integrator(NAME, lambda props: _integrator_class()(props))
    mi.register_integrator(MOMENT_NAME, lambda props: _moment_class()(props))
    mi.register_integrator(PRIMARY_NAME, lambda props: _primary_class()(props))
    _registered.add(mi.variant())


def moments_supported() -> str | None:
    """Why the active variant cannot give RGB moments (``rgbmoment``), or None."""
    if not mi.is_rgb or mi.is_polarized:
        return (f"the variance image needs an RGB variant (llvm_ad_rgb, cuda_ad_rgb, "
                f"scalar_rgb), not {mi.variant()}: a spectral sample's RGB value includes the "
                "wavelength weight, which the film applies and a nested integrator never sees")
    return None


def resolve_integrator(name: str) -> str:
    """The integrator to use for ``name`` in the active variant (``tearpath`` needs JIT)."""
    if name == NAME and mi.variant().startswith("scalar"):
        log.warning("the 'tearpath' integrator needs an LLVM or CUDA variant; using 'path' in %s",
                    mi.variant())
        return "path"
    return name


def _mis(a, b):
    a2 = dr.square(a)
    w = a2 / (a2 + dr.square(b))
    return dr.select(dr.isfinite(w), w, 0.0)


_CLASSES: dict[str, type] = {}  # by variant (mi.SamplingIntegrator differs per variant)


def _integrator_class():
    if mi.variant() in _CLASSES:
        return _CLASSES[mi.variant()]

    class TearPathIntegrator(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.max_depth = int(props.get("max_depth", 12))
            self.rr_depth = int(props.get("rr_depth", 5))
            self.hide_emitters = bool(props.get("hide_emitters", False))
            self.interfaces = int(props.get("shadow_interfaces", 8))
            self.ior = float(props.get("shadow_ior", WATER_IOR))
            # "scene": Mitsuba's emitter distribution (sampling_weight); "local": each
            # shading point's own estimate of every emitter's irradiance (:func:`_light_table`)
            self.local = str(props.get("emitter_selection", "scene")) == "local"
            # The light a smooth dielectric (tear water) reflects, traced at every such
            # vertex (:meth:`mirror`); False: found only when the path reflects.
            self.mirror_light = bool(props.get("mirror_light", True))
            self.lights = None

        def aov_names(self):
            return []

        @dr.syntax
        def shadow(self, scene, si, target, active):
            """Transmittance to the light sample's point ``target`` through specular-only transmitters,
            and whether the ray crossed any."""
            T = mi.Float(1.0)
            crossed = mi.Bool(False)
            ray = si.spawn_ray_to(target)
            n = mi.UInt32(0)
            go = mi.Bool(active)
            while dr.hint(go, max_iterations=-1, label="tearpath shadow"):
                # only the BSDF's flags and the geometric normal are read at a hit
                s = scene.ray_intersect(ray, mi.RayFlags.Minimal if SHADOW_CUTS else mi.RayFlags.All,
                                        False, go)
                hit = go & s.is_valid()
                bsdf = s.bsdf() if SHADOW_CUTS else s.bsdf(ray)
                clear = mi.has_flag(bsdf.flags(), mi.BSDFFlags.DeltaTransmission)
                F, _, _, _ = mi.fresnel(dr.abs(dr.dot(s.n, ray.d)), mi.Float(self.ior))
                T = dr.select(hit & ~clear, 0.0, dr.select(hit, T * (1.0 - F), T))
                crossed |= hit & clear
                n += 1
                ray = s.spawn_ray_to(target)
                go = hit & clear & (n < self.interfaces)
            T = dr.select(go, 0.0, T)  # still inside glass after the last allowed interface
            return T, crossed

        def mirror(self, scene, si, beta, active):
            """The light that ``si``'s smooth dielectric (tear water) mirrors, found by tracing
            the mirror direction's first segment: ``beta R Le``, with ``R`` the Fresnel
            reflectance (:func:`_mirror_table`: the dielectric's, or a thin sheet's with its
            inner reflections) and ``Le`` the emission the mirror ray meets (a light, or the
            environment where it meets nothing); and where ``si`` has such a surface at all
            (lit from outside only: inside water the mirror ray meets no light). No dispatch
            over the scene's BSDFs: each one's index of refraction is gathered by its
            registry id."""
            ident = dr.reinterpret_array(mi.UInt32, si.bsdf())
            cos_i = mi.Frame3f.cos_theta(si.wi)
            eta, thin = mi.Float(0.0), mi.Bool(False)
            for i, e, t in self.mirror_table:  # a few entries: selects of Python numbers
                eta = dr.select(ident == i, e, eta)
                thin = dr.select(ident == i, t, thin)
            go = active & si.is_valid() & (cos_i > 0.0) & (eta > 0.0)
            r, _, _, _ = mi.fresnel(cos_i, dr.select(go, eta, 1.5))
            t = 1.0 - r
            R = dr.select(thin & (r < 1.0), r + t * t * r / (1.0 - r * r), r)
            wo = mi.Vector3f(-si.wi.x, -si.wi.y, si.wi.z)
            ray = si.spawn_ray(si.to_world(wo))
            s = scene.ray_intersect(ray, mi.RayFlags.All, False, go)
            Le = s.emitter(scene, go).eval(s, go)
            return dr.select(go, beta * R * Le, 0.0), go

        def sample(self, scene, sampler, ray, medium=None, active=True):
            if self.local:
                self.lights = _light_table(scene)
            if self.mirror_light:
                self.mirror_table = _mirror_table(scene)
            # Traced once, not twice. drjit re-traces a loop's body to drop the state
            # variables the body leaves unchanged: always with its loop optimisations on,
            # else those narrower than the loop. Here they are the ray's time (one value for
            # all lanes) and two of the sampler's arrays (as wide as the loop): with the time
            # as wide as the loop and the optimisations off for these loops, the body is
            # traced once (measured: 0.11 s less a render, the same image bits).
            if not FIXED_COST_CUTS:
                return self._sample(scene, sampler, ray, medium, active)
            ray = mi.Ray3f(ray)
            ray.time = ray.time + dr.zeros(mi.Float, dr.width(ray.o))
            with dr.scoped_set_flag(dr.JitFlag.OptimizeLoops, False):
                return self._sample(scene, sampler, ray, medium, active)

        @dr.syntax
        def _sample(self, scene, sampler, ray, medium=None, active=True):
            ctx = mi.BSDFContext()
            ray = mi.Ray3f(ray)
            depth = mi.UInt32(0)
            L = mi.Spectrum(0.0)
            beta = mi.Spectrum(1.0)
            eta = mi.Float(1.0)
            active = mi.Bool(active)
            valid = mi.Bool(False)
            prev_si = dr.zeros(mi.SurfaceInteraction3f)
            prev_pdf = mi.Float(1.0)
            prev_delta = mi.Bool(True)
            rough_si = dr.zeros(mi.SurfaceInteraction3f)  # the last rough (non-delta) vertex
            rough_seen = mi.Bool(False)
            through = mi.Bool(False)  # delta transmission since the last rough vertex

            while dr.hint(active, max_iterations=self.max_depth, label="tearpath"):
                si = scene.ray_intersect(ray, mi.RayFlags.All, depth == 0, active)

                # Emission found by the path. Reached through water after a rough bounce, it is
                # weighed against the see-through shadow ray from that bounce (as if the water
                # were not there); otherwise as in ``path``.
                ds = mi.DirectionSample3f(scene, si=si, ref=prev_si)
                # Both weights are taken for the straight line from the rough vertex to the
                # light point, as its shadow ray would have sampled it, so the two sum to one.
                via = active & through
                ds_rough = mi.DirectionSample3f(scene, si=si, ref=rough_si)
                pdf_straight = rough_si.bsdf().pdf(ctx, rough_si, rough_si.to_local(ds_rough.d), via)
                if dr.hint(self.local, mode="scalar"):
                    w = _mis(prev_pdf, _pdf_local(scene, self.lights, prev_si, ds, ~prev_delta))
                    w_rough = _mis(pdf_straight, _pdf_local(scene, self.lights, rough_si, ds_rough, via))
                else:
                    w = _mis(prev_pdf, scene.pdf_emitter_direction(prev_si, ds, ~prev_delta))
                    w_rough = _mis(pdf_straight, scene.pdf_emitter_direction(rough_si, ds_rough, via))
                w = dr.select(through, w_rough, w)
                count = mi.Bool(active)
                if dr.hint(self.hide_emitters, mode="scalar"):
                    count &= depth > 0
                # Reached by a mirror reflection whose emission :meth:`mirror` added already
                # (marked by a negative pdf: after a delta lobe only its square enters a weight)
                count &= prev_pdf >= 0.0
                L = dr.select(count, L + beta * w * ds.emitter.eval(si, count), L)

                bsdf = si.bsdf(ray)
                # Only a purely null surface is see-through for the alpha channel: the hair
                # BSDF has a null component (for its back side) besides its glossy one.
                flags = bsdf.flags()
                opaque = (~mi.has_flag(flags, mi.BSDFFlags.Null)
                          | mi.has_flag(flags, mi.BSDFFlags.Smooth)
                          | mi.has_flag(flags, mi.BSDFFlags.DeltaReflection)
                          | mi.has_flag(flags, mi.BSDFFlags.DeltaTransmission))
                valid |= active & si.is_valid() & opaque
                active_next = active & si.is_valid() & (depth + 1 < self.max_depth)

                # The light the vertex's mirror lobe reflects, traced whichever lobe the path
                # takes on; the path that takes that lobe then skips the emission it meets.
                has_mirror = mi.Bool(False)
                if dr.hint(self.mirror_light and self.mirror_table is not None, mode="scalar"):
                    L_mirror, has_mirror = self.mirror(scene, si, beta, active_next)
                    L += L_mirror

                # Next-event estimation with see-through shadow rays.
                em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
                if dr.hint(self.local, mode="scalar"):
                    ds_em, em_weight = _sample_local(scene, self.lights, si, sampler.next_2d(), em)
                else:
                    ds_em, em_weight = scene.sample_emitter_direction(si, sampler.next_2d(), False, em)
                em &= ds_em.pdf != 0.0
                # The BSDF at the light sample and its next direction in one call: one
                # dispatch over the scene's BSDFs to trace (the same random numbers, in the
                # same order, as the two calls)
                u1 = sampler.next_1d()
                u2 = sampler.next_2d()
                if dr.hint(FIXED_COST_CUTS, mode="scalar"):
                    f_em, pdf_em, bs, bsdf_weight = bsdf.eval_pdf_sample(
                        ctx, si, si.to_local(ds_em.d), u1, u2, active_next)
                else:
                    f_em, pdf_em = bsdf.eval_pdf(ctx, si, si.to_local(ds_em.d), em)
                    bs, bsdf_weight = bsdf.sample(ctx, si, u1, u2, active_next)
                # No shadow ray where the BSDF sends no light towards the sample (a light below
                # the surface's horizon): that term adds 0 whatever the ray meets.
                shadow_em = em & dr.any(f_em != 0.0) if SHADOW_CUTS else em
                T, _ = self.shadow(scene, si, ds_em.p, shadow_em)
                w_em = dr.select(ds_em.delta, 1.0, _mis(ds_em.pdf, pdf_em))
                L = dr.select(em, L + beta * w_em * T * f_em * em_weight, L)

                mirrored = has_mirror & mi.has_flag(bs.sampled_type, mi.BSDFFlags.DeltaReflection)

                # Continue the path.
                delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
                transmit = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Transmission)
                through = dr.select(delta, through | (transmit & rough_seen), False)
                rough = active_next & ~delta
                rough_si = dr.select(rough, si, rough_si)
                rough_seen |= rough
                ray = si.spawn_ray(si.to_world(bs.wo))
                eta *= bs.eta
                beta *= bsdf_weight
                prev_si = si
                prev_pdf = dr.select(mirrored, -1.0, bs.pdf)
                prev_delta = delta

                beta_max = dr.max(mi.unpolarized_spectrum(beta))
                active_next &= beta_max != 0.0
                rr_prob = dr.minimum(beta_max * dr.square(eta), 0.95)
                rr_active = depth >= self.rr_depth
                beta = dr.select(rr_active, beta * dr.rcp(rr_prob), beta)
                active_next &= ~rr_active | (sampler.next_1d() < rr_prob)
                depth = dr.select(si.is_valid(), depth + 1, depth)
                active = active_next

            return L, valid, []

    _CLASSES[mi.variant()] = TearPathIntegrator
    return TearPathIntegrator



def _mirror_table(scene):
    """The scene's smooth dielectrics (tear water: ``dielectric``, ``thindielectric``) as
    (BSDF registry id, relative index of refraction, thin sheet) Python tuples, or None
    without any. A blend that holds a dielectric (the eye's shell with its cornea) is left to
    sampling: its weight is a texture no table holds. Plain numbers, not arrays: an array made
    here would be captured by the render's loops, which drjit then records twice."""
    entries = {}
    for shape in scene.shapes():
        b = shape.bsdf()
        if b is None or b.class_name() not in ("SmoothDielectric", "ThinDielectric"):
            continue
        ident = int(dr.reinterpret_array(mi.UInt32, mi.BSDFPtr(b))[0])
        entries[ident] = (ident, float(np.asarray(mi.traverse(b)["eta"]).ravel()[0]),
                          b.class_name() == "ThinDielectric")
    return list(entries.values()) or None


# --- Emitters picked by their estimated irradiance at each shading point ("local") ---------
#
# Next-event estimation picks one emitter per vertex. Mitsuba picks by the scene's fixed
# distribution (``sampling_weight``, the same everywhere); a face lit by a key light on one
# side and a fill on the other wants the key on its key side and the fill on the other, and
# no light behind the point's tangent plane. So ``emitter_selection = "local"`` estimates, at
# each vertex, the irradiance each emitter would give without occlusion:
#
# - a planar area light (a rectangle): ``L A / 5 sum_k cos_p,k cos_l,k / d_k^2`` over its
#   centre and four corners (``cos_p``: at the point, against its geometric normal on the side
#   the path came from, or its absolute value where the BSDF transmits; ``cos_l``: at the
#   light), and exactly 0 behind the light's plane (a one-sided emitter lights nothing there);
# - the environment: ``pi L`` (its mean radiance); any other emitter: the mean of the others.
#
# and picks emitter i with ``p_i = (1 - FLOOR) w_i / sum w + FLOOR / n``, n the emitters that
# can light the point at all. The floor keeps every emitter that can contribute sampled (the
# estimate knows no occlusion), so the estimator stays unbiased whatever the estimate; the
# same function gives the pdf for multiple importance sampling of emitters that a BSDF sample
# hits, evaluated at the same vertex record, so the two strategies' weights sum to one.

#: The share of next-event samples spread evenly over the emitters that can light a point.
LOCAL_FLOOR = 0.1


def _luma(values) -> float:
    import numpy as np

    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size >= 3:
        return float(0.2126 * v[0] + 0.7152 * v[1] + 0.0722 * v[2])
    return float(v.mean()) if v.size else 0.0


def _light_table(scene) -> list[dict]:
    """Per emitter of ``scene`` (in ``scene.emitters()`` order) what the local estimate needs,
    as Python numbers (see the notes above)."""
    import numpy as np

    table = []
    for e in scene.emitters():
        params = mi.traverse(e)
        keys = set(params.keys())
        if e.is_environment():
            if "radiance.value" in keys:
                lum = _luma(np.asarray(params["radiance.value"]))
            elif "data" in keys:
                data = np.asarray(params["data"], dtype=np.float64)
                lum = _luma(data.reshape(-1, data.shape[-1]).mean(axis=0)[:3])
                lum *= float(np.asarray(params["scale"]).ravel()[0]) if "scale" in keys else 1.0
            else:
                lum = None
            table.append({"kind": "env", "w": None if lum is None else math.pi * lum})
            continue
        shape = e.get_shape()
        if shape is None or "radiance.value" not in keys:
            table.append({"kind": "other"})
            continue
        sp = mi.traverse(shape)
        skeys = set(sp.keys())
        if shape.class_name() == "Rectangle" and "to_world" in skeys:  # [-1, 1]^2 at z = 0
            m = np.asarray(sp["to_world"].matrix, dtype=np.float64).reshape(4, 4)
            corners = np.array([[-1, -1, 0, 1], [1, -1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1]], float)
            v = (corners @ m.T)[:, :3]
        elif "vertex_positions" in skeys:
            v = np.asarray(sp["vertex_positions"], dtype=np.float64).reshape(-1, 3)
        else:
            v = None
        ps = shape.sample_position(0.0, mi.Point2f(0.5, 0.5))
        n = np.asarray(ps.n, dtype=np.float64).ravel()[:3]
        if v is None or len(v) != 4 or abs(np.dot(v - v.mean(axis=0), n)).max() > 1e-3 * (
                1.0 + np.abs(v).max()):
            table.append({"kind": "other"})  # not a planar quad: no geometric estimate
            continue
        table.append({"kind": "rect", "points": [v.mean(axis=0).tolist()] + v.tolist(),
                      "n": n.tolist(),
                      "LA": _luma(np.asarray(params["radiance.value"])) * float(
                          np.asarray(shape.surface_area()).ravel()[0])})
    return table


def _oriented_normal(si):
    """The geometric normal on the side the path arrived from, and whether the vertex's BSDF
    transmits (then light from both sides counts)."""
    wi = si.to_world(si.wi)
    n = dr.select(dr.dot(si.n, wi) >= 0.0, si.n, -si.n)
    two_sided = mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Transmission)
    return n, two_sided


def _local_probs(table, si):
    """``p_i`` for every emitter at the vertex ``si`` (list of Floats, summing to 1)."""
    n, two_sided = _oriented_normal(si)
    w, valid = [], []
    for row in table:
        if row["kind"] == "rect":
            c, nl = mi.Point3f(row["points"][0]), mi.Vector3f(row["n"])
            front = dr.dot(si.p - c, nl) > 0.0
            acc = mi.Float(0.0)
            for q in row["points"]:
                d = mi.Point3f(q) - si.p
                dist2 = dr.maximum(dr.squared_norm(d), 1e-6)
                dn = d * dr.rsqrt(dist2)
                cp = dr.dot(n, dn)
                cp = dr.select(two_sided, dr.abs(cp), dr.maximum(cp, 0.0))
                acc += cp * dr.maximum(-dr.dot(dn, nl), 0.0) / dist2
            w.append(dr.select(front, acc * (row["LA"] / len(row["points"])), 0.0))
            valid.append(front)
        else:
            w.append(None if row.get("w") is None else mi.Float(row["w"]))
            valid.append(mi.Bool(True))
    known = [x for x in w if x is not None]
    mean = (sum(known) / len(known)) if known else mi.Float(1.0)
    w = [mean if x is None else x for x in w]
    total = sum(w)
    count = sum(dr.select(v, 1.0, 0.0) for v in valid)
    even = dr.select(total > 0.0, LOCAL_FLOOR, 1.0)
    return [dr.select(v, (1.0 - even) * wi / dr.select(total > 0.0, total, 1.0) + even / count,
                      0.0)
            for wi, v in zip(w, valid)]


def _sample_local(scene, table, si, sample, active):
    """Next-event sample of an emitter picked by :func:`_local_probs` (Mitsuba's
    ``sample_emitter_direction`` without the visibility test, with that choice)."""
    probs = _local_probs(table, si)
    u = mi.Float(sample.x)
    index, lo, p = mi.UInt32(0), mi.Float(0.0), mi.Float(probs[0])
    acc = mi.Float(0.0)
    for i, pi in enumerate(probs[:-1]):
        acc = acc + pi
        past = u >= acc
        index = dr.select(past, i + 1, index)
        lo = dr.select(past, acc, lo)
        p = dr.select(past, probs[i + 1], p)
    u = dr.clip((u - lo) / dr.select(p > 0.0, p, 1.0), 0.0, 0.99999994)
    emitter = dr.gather(mi.EmitterPtr, scene.emitters_dr(), index, active)
    ds, weight = emitter.sample_direction(si, mi.Point2f(u, sample.y), active & (p > 0.0))
    ok = active & (p > 0.0) & (ds.pdf > 0.0)
    ds.pdf = dr.select(ok, ds.pdf * p, 0.0)
    weight = dr.select(ok, weight / dr.select(p > 0.0, p, 1.0), 0.0)
    return ds, weight


def _pdf_local(scene, table, ref, ds, active):
    """The solid-angle pdf with which :func:`_sample_local` at ``ref`` gives ``ds`` (an
    emitter a BSDF sample hit)."""
    probs = _local_probs(table, ref)
    p = mi.Float(0.0)
    emitters = scene.emitters()
    for i, pi in enumerate(probs):
        p = dr.select(ds.emitter == mi.EmitterPtr(emitters[i]), pi, p)
    return dr.select(active, p * ds.emitter.pdf_direction(ref, ds, active), 0.0)

_MOMENT_CLASSES: dict[str, type] = {}


def _moment_class():
    """``rgbmoment``: the image of the ``nested`` integrator, unchanged, plus AOVs with the first
    and second moment of each RGB channel (:data:`MOMENT_AOVS`).

    Why not Mitsuba's ``moment``. It nests ``tearpath`` too and leaves the image's bits alone,
    but its moments are of CIE XYZ (``nested.X/Y/Z``, ``m2_nested.X/Y/Z`` in 3.9.1): the
    variance of R, G or B needs E[R^2], which no combination of E[X^2], E[Y^2], E[Z^2] gives.

    Why the first moments are carried although they equal R, G, B. With the three second
    moments alone the film has 8 channels (R, G, B, A, its weight, 3 AOVs), and Mitsuba's
    ImageBlock then scatters a sample's channels as one packet (drjit's
    ``scatter_reduce_packet_dynamic`` takes that path for a power-of-two channel count), which
    accumulates in another order: measured, 105 of the 256 pixels of a 16 x 16 test image moved
    by one ulp.
    With six AOVs (11 channels, like the 5 of the plain film, no power of two) every channel is
    accumulated as without them, and the image is the same to the bit.

    With the box filter each sample lands in its pixel with weight 1, so the film's AOVs are
    the plain means over the pixel's samples: E[x] and E[x^2], exact per-sample moments.
    Only RGB variants (:func:`moments_supported`). In a scalar variant this Python ``sample``
    runs once per sample (Mitsuba warns): measured about 10x the time of ``path`` alone.
    """
    if mi.variant() in _MOMENT_CLASSES:
        return _MOMENT_CLASSES[mi.variant()]

    class RgbMomentIntegrator(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.nested = props.get("nested")
            if not isinstance(self.nested, mi.SamplingIntegrator):
                raise TypeError("rgbmoment: 'nested' must be a sampling integrator")
            why = moments_supported()
            if why:
                raise ValueError(f"rgbmoment: {why}")

        def aov_names(self):
            return list(MOMENT_AOVS) + [f"nested.{n}" for n in self.nested.aov_names()]

        def sample(self, scene, sampler, ray, medium=None, active=True):
            L, valid, aovs = self.nested.sample(scene, sampler, ray, medium, active)
            # Non-finite samples dropped, as primaryaov drops them, so that the moments
            # describe the samples the image is made of.
            L, aovs, _ = _finite_samples(L, aovs)
            rgb = mi.unpolarized_spectrum(L)
            m1 = [rgb[0], rgb[1], rgb[2]]
            return L, valid, m1 + [dr.square(c) for c in m1] + list(aovs)

    _MOMENT_CLASSES[mi.variant()] = RgbMomentIntegrator
    return RgbMomentIntegrator


def _finite_samples(L, aovs):
    """``L`` and ``aovs`` with every lane whose RGB is NaN or infinite set to 0 (and any
    non-finite AOV): (L, aovs, the mask of finite lanes)."""
    c = mi.unpolarized_spectrum(L)
    finite = dr.isfinite(c[0]) & dr.isfinite(c[1]) & dr.isfinite(c[2])
    return (dr.select(finite, L, 0.0),
            [dr.select(finite & dr.isfinite(a), a, 0.0) for a in aovs], finite)


_PRIMARY_CLASSES: dict[str, type] = {}


def tear_pixel_box(sensor, shapes, width: int, height: int) -> tuple[int, int, int, int]:
    """The pixels (x0, y0, x1, y1, inclusive) outside which no ray of a ``perspective``
    ``sensor`` can meet any of ``shapes``: the bounding box of the film points of the corners
    of the shapes' bounding boxes, one pixel wider on each side (rounding), within the film.

    Why it holds. A pinhole camera's rays all pass through its centre, so the film points
    whose rays meet a convex body in front of the camera are the body's perspective image: the
    convex hull of its corners' images, for a box. The whole film where the camera is not a
    pinhole (another sensor type), where a corner is not in front of the camera, and where
    a film point is not finite; an empty box (x0 > x1) without shapes."""
    whole = (0, 0, width - 1, height - 1)
    if not shapes:
        return (0, 0, -1, -1)
    if sensor.class_name() != "PerspectiveCamera":
        return whole
    corners = []
    for shape in shapes:
        b = shape.bbox()
        lo, hi = np.array(b.min, np.float64), np.array(b.max, np.float64)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            return whole
        corners += [[(lo, hi)[(k >> a) & 1][a] for a in range(3)] for k in range(8)]
    c = np.array(corners, np.float64)
    m = np.array(sensor.world_transform().matrix, np.float64).reshape(4, 4)
    forward = m[:3, 2] / np.linalg.norm(m[:3, 2])
    if np.any((c - m[:3, 3]) @ forward <= 1e-6 * (1.0 + np.abs(c).max())):
        return whole
    it = dr.zeros(mi.Interaction3f, len(c))
    it.p = mi.Point3f(*(c[:, a].astype(np.float32) for a in range(3)))
    ds, _ = sensor.sample_direction(it, mi.Point2f(0.5, 0.5))
    uv = np.array(ds.uv, np.float64).reshape(2, -1)
    if not np.all(np.isfinite(uv)):
        return whole
    x0, y0 = (int(np.floor(uv[a].min())) - 1 for a in range(2))
    x1, y1 = (int(np.floor(uv[a].max())) + 1 for a in range(2))
    return (max(x0, 0), max(y0, 0), min(x1, width - 1), min(y1, height - 1))


@dr.syntax
def _tear_cells(scene, sensor, xs, ys, px, py, j, spp: int, n: int, tears, box):
    """How many of each lane's tear-mask cells (``j``, ``j + spp``, ... of its pixel's n x n)
    see a tear first (see :func:`_primary_class`); lanes of pixels outside ``box`` (opaque
    x0, y0, x1, y1: :func:`tear_pixel_box`) trace none."""
    cells = mi.Float(0.0)
    k = mi.UInt32(0)
    rounds = math.ceil(n * n / spp)
    x0, y0, x1, y1 = box
    px, py = mi.Int32(px), mi.Int32(py)
    inside = (px >= x0) & (px <= x1) & (py >= y0) & (py <= y1)
    # the values only read are kept out of the loop state: drjit would trace the body a
    # second time to drop them from it
    while dr.hint(inside & (k < rounds), label="primaryaov cells",
                  exclude=[inside, j, px, py, tears, xs, ys]):
        c = j + k * spp
        on = c < n * n
        cy = c // n
        cx = c - cy * n
        pos = mi.Point2f(dr.gather(mi.Float, xs, px * n + cx, on),
                         dr.gather(mi.Float, ys, py * n + cy, on))
        ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5), on)
        si = scene.ray_intersect(ray, on)
        shape = dr.reinterpret_array(mi.UInt32, si.shape)
        tear = mi.Bool(False)
        for t in tears:
            tear |= shape == t
        cells += dr.select(on & si.is_valid() & tear, 1.0, 0.0)
        k += 1
    return cells


@dr.syntax
def _centre_hit(scene, sensor, xc, yc, px, py, first):
    """Where the ray through each pixel's centre meets the scene, traced by the lanes
    ``first``: (hit, point, shading normal)."""
    hit = mi.Bool(False)
    p = mi.Point3f(0.0)
    nrm = mi.Normal3f(0.0)
    k = mi.UInt32(0)
    while dr.hint(k < 1, label="primaryaov centre", exclude=[first, px, py, xc, yc]):
        pos = mi.Point2f(dr.gather(mi.Float, xc, px, first), dr.gather(mi.Float, yc, py, first))
        ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5), first)
        si = scene.ray_intersect(ray, first)
        hit = first & si.is_valid()
        p = mi.Point3f(si.p)
        nrm = mi.Normal3f(si.sh_frame.n)
        k += 1
    return hit, p, nrm


def _primary_class():
    """``primaryaov``: the image of the ``nested`` integrator, unchanged, plus the primary-ray
    AOVs of :data:`PRIMARY_AOVS`, all in the one ``mi.render`` (one kernel, no second pass).

    Lanes. Mitsuba's render loop (JIT variants) traces ``width x height x spp`` lanes, lane
    ``i`` being sample ``i % spp`` of pixel ``i // spp`` (row-major); ``sample`` sees them all
    at once. Sample ``j`` of a pixel traces the tear-mask cells ``j, j + spp, ...`` of its
    ``n x n`` cells (``subpixels`` n): the rays of :func:`render.masks.tear_coverage`, from the
    same float32 film positions (:func:`render.masks.cell_positions`), through
    ``sensor.sample_ray`` and ``scene.ray_intersect`` as there, so each cell sees what the
    separate pass saw and the mask is the same to the bit; sample 0 also traces the ray through
    the pixel's centre (depth and normals). The cell count is written as a float (an integer:
    the sum is exact in any order); the centre ray's hit point and normal only by sample 0
    (every other sample adds exactly 0).

    Tears are the shapes whose id starts with ``tear_``, compared by registry id (passed as
    opaque values, so one kernel serves every scene of the same make-up).

    Film sums that depend on thread timing. drjit's LLVM backend runs a kernel in blocks of
    lanes (:func:`render.film.launch_block_size`), one thread a block; where a block boundary
    falls inside a pixel's samples (spp not a power of two), two threads add that pixel's
    samples into the film and the order of their float additions, so the pixel's last bits,
    varies from run to run. Each such pixel's samples (R, G, B and alpha) are scattered into
    :attr:`straddle` (one slot per block boundary, each lane its own entry: no race), and
    :func:`render.film.settle` replaces those pixels by a sum in a fixed order.
    """
    if mi.variant() in _PRIMARY_CLASSES:
        return _PRIMARY_CLASSES[mi.variant()]

    from render import film as _film

    class PrimaryAovIntegrator(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.nested = props.get("nested")
            if not isinstance(self.nested, mi.SamplingIntegrator):
                raise TypeError("primaryaov: 'nested' must be a sampling integrator")
            self.subpixels = int(props.get("subpixels", 4))
            self.tear_prefix = str(props.get("tear_prefix", "tear_"))
            self.layout = None  # where the next render's block boundaries cut pixels
            self.straddle = None  # and those pixels' samples, after it
            self._ready = None
            self._cells = None
            self.box = None  # the pixels whose rays can meet a tear (:func:`tear_pixel_box`)

        def aov_names(self):
            names = [f"nested.{n}" for n in self.nested.aov_names()] + list(PRIMARY_AOVS)
            if _power_of_two(FILM_BASE_CHANNELS + len(names)):
                names.append(PRIMARY_PAD)  # see PRIMARY_PAD
            return names

        def prepare(self, scene, spp: int) -> None:
            """Set up the next render of ``scene`` at ``spp`` (call before ``mi.render``):
            the cells' film positions, the tears' registry ids and the buffer for cut pixels,
            all evaluated here, so that ``sample`` evaluates nothing and the render stays one
            kernel (an evaluation inside ``sample`` split it into several, each compiled
            anew)."""
            from render.masks import cell_positions

            size = scene.sensors()[0].film().crop_size()
            width, height = int(size[0]), int(size[1])
            if self._cells is None or self._cells[0] != (width, height):
                n = self.subpixels
                arrays = (*cell_positions(width, height, n), *cell_positions(width, height, 1))
                self._cells = ((width, height), tuple(mi.Float(a) for a in arrays))
            shapes = [s for s in scene.shapes() if s.id().startswith(self.tear_prefix)]
            tears = [dr.opaque(mi.UInt32, int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]))
                     for s in shapes]
            # Only the pixels whose rays can meet a tear trace its cells (the rest would count
            # 0): the mask's bits unchanged, the render a fixed 16 rays a pixel cheaper
            self.box = (tear_pixel_box(scene.sensors()[0], shapes, width, height)
                        if FIXED_COST_CUTS else (0, 0, width - 1, height - 1))
            box = tuple(dr.opaque(mi.Int32, v) for v in self.box)
            self.layout = _film.straddling(width, height, int(spp))
            buf = None
            if self.layout.slots:  # one buffer a channel: a second scatter into a buffer
                # would evaluate the first (and with it the whole path) in a kernel of its own
                buf = [dr.zeros(mi.Float, self.layout.slots * int(spp)) for _ in range(4)]
                dr.make_opaque(*buf)
            self._ready = (width, height, int(spp), tears, box, buf)
            self.straddle = None
            dr.eval()

        def sample(self, scene, sampler, ray, medium=None, active=True):
            L, valid, aovs = self.nested.sample(scene, sampler, ray, medium, active)
            # A sample that came out NaN or infinite (a rare degenerate path: measured, one
            # sample in an eye's pupil at 384 x 384, 16 spp) is dropped: it adds 0, and is
            # counted in fx.dropped, instead of making its pixel NaN (written as black).
            L, aovs, finite = _finite_samples(L, aovs)
            if self._ready is None:
                raise RuntimeError("primaryaov: call prepare(scene, spp) before each render")
            width, height, spp, tears, box, buf = self._ready
            self._ready = None
            lanes = dr.width(ray.o.x)
            if spp * width * height != lanes:
                raise RuntimeError(f"primaryaov: {lanes} lanes for a {width}x{height} film at "
                                   f"{spp} spp")
            xs, ys, xc, yc = self._cells[1]
            n = self.subpixels
            lane = dr.arange(mi.UInt32, lanes)
            pixel = lane // spp
            j = lane - pixel * spp
            py = pixel // width
            px = pixel - py * width
            sensor = scene.sensors()[0]
            # Symbolic loops, so that the rays are traced inside the render's one kernel (an
            # eager ray_intersect here evaluates its inputs, and with them the whole path).
            cells = (_tear_cells(scene, sensor, xs, ys, px, py, j, spp, n, tears, box) if tears
                     else mi.Float(0.0))
            hit, p, nrm = _centre_hit(scene, sensor, xc, yc, px, py, j == 0)
            zero = mi.Float(0.0)
            extra = [cells, dr.select(hit, 1.0, 0.0)]
            extra += [dr.select(hit, p[i], zero) for i in range(3)]
            extra += [dr.select(hit, nrm[i], zero) for i in range(3)]
            extra.append(dr.select(finite, 0.0, 1.0))
            if buf is not None:  # the samples of pixels two threads add into the film
                block = self.layout.block
                lo = pixel * spp
                hi = lo + (spp - 1)
                across = (lo // block) != (hi // block)
                at = (hi // block - 1) * spp + j
                rgb = mi.unpolarized_spectrum(L)
                keep = across & mi.Bool(active)
                for target, v in zip(buf, (rgb[0], rgb[1], rgb[2], dr.select(valid, 1.0, 0.0))):
                    dr.scatter(target, v, at, keep)
                self.straddle = buf
            extra = list(aovs) + extra
            if _power_of_two(FILM_BASE_CHANNELS + len(extra)):
                extra.append(mi.Float(0.0))
            return L, valid, extra

    _PRIMARY_CLASSES[mi.variant()] = PrimaryAovIntegrator
    return PrimaryAovIntegrator
