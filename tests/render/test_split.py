"""The skin split by where its blend weights are constant (render/split.py): each part's BSDF
is the tree with the constant blends replaced by the child they select, the parts cover every
triangle once and do not change as a tear wets the skin, and the split skin renders the whole
tree's pixels."""

import numpy as np
import pytest
import trimesh
from _stand_ins import CLOSE_CAMERA, drop_in_front, egg, stimulus, write_mesh

from render import materials
from render.split import (
    MIXED,
    ONE,
    ZERO,
    SplitMesh,
    blend_attributes,
    face_states,
    parts,
    prune,
)

WET = (materials.WETNESS_ATTRIBUTE, materials.SUBMERGED_ATTRIBUTE)


def _skin_tree():
    """The scan-based head's skin tree: caruncle film over relief over wet skin."""
    wet = materials.wet_skin_bsdf(0.35)
    relieved = materials.skin_relief_bsdf(wet, np.tile([0.0, 0.0, 1.0], (4, 4, 1)))
    return materials.moist_caruncle_bsdf(relieved), wet


def _leaves(node):
    kids = [v for k, v in node.items() if k.startswith("bsdf") and isinstance(v, dict)]
    return [node] if not kids else [x for k in kids for x in _leaves(k)]


def test01_prune_replaces_a_constant_blend_by_the_child_it_selects():
    tree, wet = _skin_tree()
    assert blend_attributes(tree) == [materials.CARUNCLE_ATTRIBUTE, materials.RELIEF_ATTRIBUTE,
                                      materials.SUBMERGED_ATTRIBUTE, materials.WETNESS_ATTRIBUTE]
    assert len(_leaves(tree)) == 7  # principled BSDFs Mitsuba evaluates at every skin point
    dry = {materials.CARUNCLE_ATTRIBUTE: ZERO, materials.RELIEF_ATTRIBUTE: ONE,
           materials.SUBMERGED_ATTRIBUTE: ZERO, materials.WETNESS_ATTRIBUTE: ZERO}
    pruned, name = prune(tree, dry)
    # caruncle 0 -> the relieved skin; relief 1 -> the normal map; dry -> the dry principled
    assert pruned["type"] == "normalmap" and pruned["bsdf"] == wet["bsdf_0"]["bsdf_0"]
    assert name == "caruncle0_relief1_submerged0_wetness0"
    # the plain (unrelieved) child under relief 0: the normal map's subtree is not visited
    pruned, name = prune(tree, {**dry, materials.RELIEF_ATTRIBUTE: ZERO})
    assert pruned == wet["bsdf_0"]["bsdf_0"] and name == "caruncle0_relief0_submerged0_wetness0"
    # under water: the submerged skin whatever the wetness (which is then not visited)
    pruned, name = prune(tree, {**dry, materials.SUBMERGED_ATTRIBUTE: ONE})
    assert pruned["bsdf"] == wet["bsdf_1"] and "wetness" not in name
    # weights in between keep their blends; an attribute not named is in between
    whole, name = prune(tree, {})
    assert whole == tree and name == "caruncleb_reliefb_submergedb_wetnessb"
    assert len(_leaves(prune(tree, {materials.RELIEF_ATTRIBUTE: ONE})[0])) == 4


def test02_a_triangles_state_is_zero_or_one_only_at_all_three_corners():
    faces = np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4], [3, 4, 5]])
    v = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.5])  # 1.5 counts as 1 (blendbsdf clips)
    assert face_states(v, faces).tolist() == [ZERO, MIXED, MIXED, ONE]
    rgb = np.stack([v * 0, v, v * 0], axis=1)  # several channels: the largest
    assert face_states(rgb, faces).tolist() == [ZERO, MIXED, MIXED, ONE]
    assert face_states(np.full(6, 1e-9), faces).tolist() == [MIXED] * 4


def _mesh_weights(seed):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    rng = np.random.default_rng(seed)
    z = mesh.vertices[:, 2] / 50.0
    attrs = {materials.RELIEF_ATTRIBUTE: np.clip(3.0 * z, 0.0, 1.0),  # 0 below, fading, 1 above
             materials.CARUNCLE_ATTRIBUTE: np.where(mesh.vertices[:, 0] > 40.0, 0.5, 0.0),
             materials.WETNESS_ATTRIBUTE: np.zeros(len(z)),
             materials.SUBMERGED_ATTRIBUTE: np.zeros(len(z))}
    return mesh, attrs, rng


def test03_the_parts_cover_every_triangle_once_and_stay_as_a_tear_wets_the_skin():
    tree, _ = _skin_tree()
    mesh, attrs, rng = _mesh_weights(4)
    dry = parts(tree, mesh.faces, attrs, whole=WET)
    wet_attrs = dict(attrs)
    wet_attrs[materials.WETNESS_ATTRIBUTE] = np.where(rng.random(len(mesh.vertices)) < 0.1,
                                                      rng.random(len(mesh.vertices)), 0.0)
    wet = parts(tree, mesh.faces, wet_attrs, whole=WET)
    assert [p.name for p in dry] == [p.name for p in wet]  # the same parts, wet or not
    for ps in (dry, wet):
        index = np.concatenate([p.index for p in ps])
        assert np.array_equal(np.sort(index), np.arange(len(mesh.faces)))
    whole = {p.name: p for p in wet}["caruncleb_reliefb_submergedb_wetnessb"]
    touched = np.flatnonzero(face_states(wet_attrs[materials.WETNESS_ATTRIBUTE], mesh.faces)
                             != ZERO)
    assert touched.size > 0 and np.array_equal(np.sort(whole.index), touched)
    assert whole.bsdf == tree
    assert {p.name: p for p in dry}[whole.name].index.size == 0  # dry: the part is empty
    # each part's BSDF is the tree pruned by its triangles' states
    for p in dry:
        st = {n: int(face_states(attrs[n], mesh.faces[p.index[:1]])[0])
              for n in attrs} if p.index.size else None
        if st is not None:
            assert prune(tree, st)[0] == p.bsdf
    # a split mesh written in place: the loaded parts' faces under new weights
    from render.scene import ShapeSpec

    spec = ShapeSpec("skin", "skin", mesh.vertices, mesh.faces, None, tree, attrs)
    split = SplitMesh(spec, whole=WET)
    keys = [k for k, _ in split.faces(wet_attrs)]
    assert keys == ["skin_" + p.name for p in dry]
    empty = dict(split.faces(None))["skin_" + whole.name]
    assert empty.tolist() == [[0, 0, 0]]  # no triangle: one of zero area, which no ray meets


@pytest.mark.render
@pytest.mark.slow
def test04_the_split_skin_renders_the_pixels_of_the_whole_tree(tmp_path, variant):
    """A drop in front of the egg: the skin split into its parts and the skin with its whole
    (wet-skin) tree on every triangle give the same image to float rounding (a blend of weight
    0 is its first child; measured: a few pixels one unit in the last place apart)."""
    from fxgen.frames import FrameSource
    from render.pair import Renderer, render_estimate
    from render.scene import build_shapes, load_scene, render_specs, scene_dict

    face = egg(4)
    a = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "a.ply")
    stim = stimulus(face, tears=({"kind": "mesh", "name": "a", "path": a},),
                    camera=CLOSE_CAMERA, render={"resolution": [48, 48], "spp": 4})
    fr = FrameSource.for_stimulus(stim, face).at(0.0)
    r = Renderer(stim)
    specs = r.shape_specs(fr, with_tear=True)
    split = render_specs(specs)
    assert len(split) > len(specs)
    skin = [s for s in split if s.key.startswith("skin")]
    assert sum(len(s.faces) for s in skin if len(s.faces) > 1) == len(specs[0].faces)
    images = []
    for ss in (specs, split):
        scene = load_scene(scene_dict(stim.camera, stim.lights, stim.settings, build_shapes(ss)))
        images.append(render_estimate(scene, stim.settings)[0])
        del scene
    assert np.isfinite(images[0]).all() and images[0][..., :3].max() > 0.1
    assert np.abs(images[1] - images[0]).max() <= 1e-6 * max(1.0, float(images[0].max()))
