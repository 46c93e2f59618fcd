"""Geometry at any time: the one frame source of a stimulus.

A :class:`FrameSource` builds what does not change once (the face, the expression layers bound
to it, a user's tear meshes) and gives, for any animation time, a :class:`Frame`: the skin
moved by the expressions, every tear that exists then and the skin's wetness, together. Every
command that makes geometry (mesh, preview, render, animate, export, study) takes its frames
from here.
"""

from __future__ import annotations

import json
import logging
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from fxgen.errors import InputError
from fxgen.face.model import Face
from fxgen.layers import Deformer, prepare
from fxgen.proximity import MAX_TEAR_EMBED_MM, check_tears_outside_skin
from fxgen.spec.expression import read_arkit_track
from fxgen.spec.face import FaceSpec
from fxgen.spec.tear import DripTear, MeshTear, PoolTear, ShedTear
from fxgen.tears import tears_at

__all__ = ["Frame", "FrameSource", "build_face"]

log = logging.getLogger(__name__)

#: Moved faces kept per rest face (:meth:`FrameSource.face_at`).
MOVED_FACES_KEPT = 4


def build_face(spec: FaceSpec) -> Face:
    """The face a spec names: a user's mesh with its landmarks (paths as resolved), the
    scan-based head (the default) or the procedural head."""
    from fxgen.face.relief import with_skin_relief

    if spec.mesh is not None:
        from fxgen.face.loading import load_face

        face = load_face(spec.mesh, spec.landmarks, skin_tone=spec.tone)
        return with_skin_relief(face, spec.skin_relief)
    if spec.model == "ict":
        from fxgen.face.ict import ict_head

        return ict_head(spec.seed, identity=spec.identity, skin_tone=spec.skin_tone,
                        hair=spec.hair, redness=spec.redness.as_dict(),
                        skin_relief=spec.skin_relief)
    from fxgen.face.procedural import procedural_head

    face = procedural_head(spec.seed, skin_tone=spec.skin_tone, **spec.params)
    return with_skin_relief(face, spec.skin_relief)


@dataclass(frozen=True, eq=False)
class Frame:
    """Everything geometric at one time.

    Attributes
    ----------
    time : float
        Animation time, s.
    face : Face
        The face at this time (its skin, and the parts of a face with blendshapes, moved by
        the expressions; landmarks as at rest).
    tears : tuple of (str, trimesh.Trimesh)
        Every tear that exists now, named.
    wetness : (n_skin,) float32 or None
        How wet each skin vertex is, in [0, 1] (None when not asked for).
    generated : tuple of str
        The tears fxgen's own models built on this frame's face (drip, shed, pool): outside the skin
        by construction. A user's tear meshes are not among them.
    allowance_mm : mapping of str to float
        How deep each tear's vertices may lie inside the skin.
    menisci : tuple of (str, str, trimesh.Trimesh)
        The face's own lower-lid tear menisci (side suffix, name, water shell): in both images
        of a pair (:attr:`fxgen.spec.face.FaceSpec.lid_meniscus_mm`).
    pool_sides : frozenset of str
        The sides (``"l"``, ``"r"``) with a ``pool`` tear, whose meniscus replaces the face's
        own there in the with-tear image.
    """

    time: float
    face: Face
    tears: tuple = ()
    wetness: np.ndarray | None = None
    generated: tuple = ()
    allowance_mm: dict = field(default_factory=dict)
    menisci: tuple = ()
    pool_sides: frozenset = frozenset()

    def lid_menisci(self, with_tear: bool) -> tuple:
        """The face's menisci one image shows, as (name, mesh): all of them without the tear;
        with it, none on a side whose ``pool`` tear holds its own."""
        return tuple((name, mesh) for side, name, mesh in self.menisci
                     if not (with_tear and side in self.pool_sides))

    def check_tears(self, *, generated: bool = True) -> None:
        """:class:`InputError` naming a tear that lies inside the skin. ``generated=False``
        checks only the user's tear meshes (fxgen's own are outside by construction; their
        tests say so)."""
        tears = [(n, m) for n, m in self.tears if generated or n not in self.generated]
        check_tears_outside_skin(self.face, tears, allowance_mm=self.allowance_mm)


class FrameSource:
    """The face, its expression layers and its tears, evaluated at any time.

    One deformation: the skin at time ``t`` is ``rest + B(t) + P(t) n_rest``, where ``B(t)`` is
    the blendshape layers' movement (``sum_i w_i(t) delta_i`` over the face's blendshapes, which
    moves its parts too: eyes, teeth, lashes) and ``P(t)`` the pattern layers' displacement along
    the rest-pose normals (:mod:`fxgen.layers`), so the paper's wrinkles ride on the movement.
    A face without blendshapes (the procedural head, a user's mesh) skips the blendshape layers
    and says so once in the log: its expressions are wrinkles only.

    Parameters
    ----------
    face : Face
        The rest face.
    layers : sequence of fxgen.spec.expression.Layer
        Expression layers, bound to the face once (shared by every source of the same face
        and layers).
    tears : sequence of DripTear, ShedTear, PoolTear or MeshTear
        fxgen's tears are built on each frame's skin (a pool on each frame's lids and eyes); a mesh tear's file is read once.
    blendshapes : sequence of fxgen.spec.expression.BlendshapeLayer
        Movement layers; their ARKit tracks are read once.
    """

    def __init__(self, face: Face, layers=(), tears=(), blendshapes=(), *,
                 lid_meniscus_mm: float = 0.0):
        self.face = face
        self.lid_meniscus_mm = float(lid_meniscus_mm)
        self.layers = tuple(layers)
        self.blendshapes = tuple(b for b in blendshapes if b.scale > 0.0)
        if self.blendshapes and face.morphs is None:
            log.warning("the face from %r has no blendshapes: the expressions' movement (%s) "
                        "is skipped, their wrinkles are kept", face.source,
                        ", ".join(b.name for b in self.blendshapes))
            self.blendshapes = ()
        self.tracks = {b.name: read_arkit_track(b.track, b.track_fps, b.track_subframe)
                       for b in self.blendshapes if b.track is not None}
        self.deformer: Deformer | None = None
        self._layers_key = None
        if self.layers:
            key = ("deformer", tuple(json.dumps(la.model_dump(mode="json"), sort_keys=True)
                                     for la in self.layers))
            self.deformer = face.memo(key, lambda: prepare(face, self.layers))
            self._layers_key = key
        self.tear_specs = [t for t in tears if isinstance(t, (DripTear, ShedTear, PoolTear))]
        self.mesh_tears = [(t.name, _read_tear_mesh(t), MAX_TEAR_EMBED_MM + t.embed_depth_mm)
                           for t in tears if isinstance(t, MeshTear)]

    @classmethod
    def for_stimulus(cls, stim, face: Face | None = None) -> "FrameSource":
        """The frame source of a resolved stimulus (:class:`fxgen.spec.ResolvedStimulus`);
        ``face`` is the face given in code when the stimulus was resolved with its fingerprint,
        or the face its spec names, already built."""
        if face is None:
            if stim.face_fingerprint is not None:
                raise InputError(f"{stim.source}: the stimulus's face was given in code; pass it")
            face = build_face(stim.face)
        return cls(face, stim.layers, stim.tears, stim.blendshapes,
                   lid_meniscus_mm=stim.face.lid_meniscus_mm)

    def weights_at(self, time: float) -> dict[str, float]:
        """The blendshape weights at ``time``, summed over the blendshape layers (only the
        shapes some layer moves; none on a face without blendshapes)."""
        total: dict[str, float] = {}
        for b in self.blendshapes:
            for k, v in b.static_weights(time).items():
                total[k] = total.get(k, 0.0) + v
            if b.track is not None:
                since = float(time) - b.schedule.onset
                for k, v in self.tracks[b.name].at(since).items():
                    total[k] = total.get(k, 0.0) + b.scale * v
        return total

    def face_at(self, time: float) -> Face:
        """The face at ``time``: the rest face itself when no expression moves it.

        The moved faces of the last few states are kept on the rest face
        (:data:`MOVED_FACES_KEPT`) and shared by every source of the same face: the
        with-tear and without-tear images of a time, and stimuli that differ only in their
        tears, get one face object, whose normals, tear paths and drip hang points are
        computed once."""
        weights = {k: v for k, v in self.weights_at(time).items() if v != 0.0}
        if not weights and self.deformer is None:
            return self.face
        key = (self._layers_key, tuple(sorted(weights.items())),
               float(time) if self.deformer is not None else None)
        kept = self.face.memo(("moved_faces",), OrderedDict)
        if key in kept:
            kept.move_to_end(key)
            return kept[key]
        face = self._face_at(time, weights)
        kept[key] = face
        while len(kept) > MOVED_FACES_KEPT:
            kept.popitem(last=False)
        return face

    def _face_at(self, time: float, weights: dict) -> Face:
        if not weights:
            return self.deformer.face_at(time)
        morphs = self.face.morphs
        coarse = morphs.coarse_delta(weights)
        skin = (np.asarray(self.face.skin.vertices) if self.deformer is None
                else self.deformer.deform(time))
        skin = skin + morphs.skin_delta(weights, coarse)
        parts = {name: np.asarray(self.face.parts[name].mesh.vertices) + d
                 for name, d in morphs.part_deltas(weights, coarse).items()
                 if name in self.face.parts}
        return self.face.with_skin_vertices(skin, parts)

    def at(self, time: float, *, wetness: bool = True, tears: bool = True) -> Frame:
        """Everything geometric at animation ``time`` (see :class:`Frame`); ``wetness=False``
        skips the skin's wetness (mesh export needs none), ``tears=False`` the tears (and
        their wetness: a without-tear image needs the face alone)."""
        time = float(time)
        if not np.isfinite(time):
            raise InputError(f"time must be finite, got {time!r}")
        face = self.face_at(time)
        wet = np.zeros(len(face.skin.vertices), np.float32) if wetness else None
        menisci = self.menisci(face)
        pools = frozenset(t.suffix for t in self.tear_specs if isinstance(t, PoolTear))
        if not tears:
            return Frame(time, face, (), wet, menisci=menisci, pool_sides=pools)
        tears: list = []
        if self.tear_specs:
            tears, w = tears_at(face, self.tear_specs, time)
            if wetness:
                wet = w
        generated = tuple(name for name, _ in tears)
        tears += [(name, mesh) for name, mesh, _ in self.mesh_tears]
        allowance = {name: depth for name, _, depth in self.mesh_tears}
        return Frame(time, face, tuple(tears), wet, generated, allowance, menisci, pools)

    def menisci(self, face: Face) -> tuple:
        """The face's own lower-lid menisci at its current pose (see :class:`Frame`), kept on
        the face (the with-tear and without-tear images of a time share them)."""
        if self.lid_meniscus_mm <= 0.0:
            return ()
        from fxgen.tears.meniscus import has_lid_margin, meniscus_mesh

        def build():
            out = []
            for suffix in ("l", "r"):
                if has_lid_margin(face, suffix):
                    men = meniscus_mesh(face, suffix, self.lid_meniscus_mm,
                                        where=f"face lid_meniscus_mm ({suffix})")
                    out.append((suffix, f"lid_meniscus_{suffix}", men.mesh))
            return tuple(out)

        return face.memo(("lid_menisci", self.lid_meniscus_mm), build)


def _read_tear_mesh(tear: MeshTear):
    import trimesh

    try:
        mesh = trimesh.load(tear.path, process=False, force="mesh")
    except Exception as err:  # trimesh raises many kinds on a bad file
        raise InputError(f"tear {tear.name!r}: cannot read mesh {tear.path}: {err}") from None
    if not len(getattr(mesh, "faces", ())):
        raise InputError(f"tear {tear.name!r}: mesh {tear.path} has no triangles")
    if not np.isfinite(np.asarray(mesh.vertices)).all():
        raise InputError(f"tear {tear.name!r}: mesh {tear.path} has NaN or infinite vertices")
    return mesh
