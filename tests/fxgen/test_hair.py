"""Hair strands (fxgen.face.hair): seeded, rooted on the skin, outside the skin and the eyes,
carried along when the skin moves; only the scan-based head gets them."""

from __future__ import annotations

import numpy as np
import pytest

from fxgen.face import hair
from fxgen.proximity import SurfaceIndex, penetration_depth

FAST = ("brows", "lashes")  # the scalp takes several seconds to lay out: see the slow test


@pytest.fixture(scope="module")
def ict3(tmp_path_factory):
    from fxgen.face.ict import ict_head

    return ict_head(seed=3)


@pytest.fixture(scope="module")
def strands(ict3):
    return hair.strands_at(ict3, FAST)


def _lengths(s: hair.Strands) -> np.ndarray:
    seg = np.linalg.norm(np.diff(s.points, axis=0), axis=1)
    seg[s.offsets[1:-1] - 1] = 0.0  # no segment between one strand's tip and the next root
    return np.add.reduceat(np.r_[seg, 0.0], s.offsets[:-1])


@pytest.mark.slow
def test01_groups_counts_and_sizes(strands):
    assert strands.groups == FAST
    assert np.isfinite(strands.points).all() and np.isfinite(strands.radius).all()
    brows, lashes = strands.select("brows"), strands.select("lashes")
    assert 1500 <= brows.n_strands <= 2600
    assert 250 <= lashes.n_strands <= 400
    lb, ll = _lengths(brows), _lengths(lashes)
    assert 5.0 < np.median(lb) < 11.0 and lb.max() < 13.0
    assert 7.0 < np.median(ll) < 11.0 and ll.max() < 12.5
    assert (strands.radius > 0).all() and strands.radius.max() <= 0.06 + 1e-12
    assert brows.pigment[0][0] > 1.3  # darker than Mitsuba's default brown


@pytest.mark.slow
def test02_deterministic_by_seed(ict3):
    a = hair._build_layout(ict3, FAST, 7)
    b = hair._build_layout(ict3, FAST, 7)
    c = hair._build_layout(ict3, FAST, 8)
    for name in ("triangle", "bary", "local", "radius", "offsets", "group"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.bary, c.bary)


def test03_roots_lie_on_the_skin(ict3, strands):
    _, dist, _, _ = SurfaceIndex(ict3.skin.vertices, ict3.skin.faces).closest(strands.roots())
    assert dist.max() < 1e-6


def test04_no_point_inside_the_skin_or_the_eyes(ict3, strands):
    depth = penetration_depth(ict3.skin, strands.points, vertex_faces=ict3.skin_vertex_faces())
    assert depth.max() < 1e-9
    lashes = strands.select("lashes")
    for side in "lr":
        eye = ict3.parts[f"eye_{side}.outer"].mesh
        assert penetration_depth(eye, lashes.points).max() == 0.0


def test05_lashes_sit_on_both_lids_of_both_eyes(ict3, strands):
    roots = strands.select("lashes").roots()
    for side, sign in (("l", 1.0), ("r", -1.0)):
        inner = ict3.landmarks[f"eye_inner_corner_{side}"]
        outer = ict3.landmarks[f"eye_outer_corner_{side}"]
        here = roots[np.sign(roots[:, 0]) == sign]
        eye_y = 0.5 * (inner[1] + outer[1])
        assert (here[:, 1] > eye_y).sum() >= 100  # upper lid
        assert (here[:, 1] < eye_y).sum() >= 30  # lower lid
        lo, hi = sorted((inner[0], outer[0]))
        assert (here[:, 0] > lo - 3).all() and (here[:, 0] < hi + 6).all()


def test06_brows_above_the_eyes(ict3, strands):
    roots = strands.select("brows").roots()
    for side, sign in (("l", 1.0), ("r", -1.0)):
        inner = ict3.landmarks[f"eye_inner_corner_{side}"]
        outer = ict3.landmarks[f"eye_outer_corner_{side}"]
        here = roots[np.sign(roots[:, 0]) == sign]
        rise = here[:, 1] - 0.5 * (inner[1] + outer[1])
        assert 12.0 < np.median(rise) < 28.0
        assert abs(here[:, 0]).min() < abs(inner[0])  # the head starts inside the inner corner
        assert abs(here[:, 0]).max() > abs(outer[0])  # the tail passes the outer corner


def test07_strands_move_with_the_skin(ict3, strands):
    v = np.asarray(ict3.skin.vertices)
    shift = np.array([3.0, -2.0, 5.0])
    moved = hair.strands_at(ict3.with_skin_vertices(v + shift), FAST)
    np.testing.assert_allclose(moved.points, strands.points + shift, atol=1e-9)
    # a rigid rotation about y carries every strand with it
    a = np.radians(20.0)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    turned = hair.strands_at(ict3.with_skin_vertices(v @ rot.T), FAST)
    np.testing.assert_allclose(turned.points, strands.points @ rot.T, atol=1e-8)
    # a local bulge moves the strands rooted there and not the others
    bump = v.copy()
    near = np.linalg.norm(v - ict3.landmarks["eye_outer_corner_l"], axis=1) < 25.0
    bump[near, 1] += 2.0
    bumped = hair.strands_at(ict3.with_skin_vertices(bump), FAST)
    moved_roots = np.linalg.norm(bumped.roots() - strands.roots(), axis=1)
    assert moved_roots.max() > 1.0 and np.median(moved_roots) == 0.0
    assert np.isfinite(bumped.points).all()


def test08_rest_layout_is_memoised(ict3):
    moved = ict3.with_skin_vertices(np.asarray(ict3.skin.vertices) + 1.0)
    assert hair.hair_layout(moved, FAST) is hair.hair_layout(ict3, FAST)


@pytest.mark.slow
def test09_only_the_scan_based_head_has_hair(head, ict3):
    from fxgen.errors import InputError
    from fxgen.face.appearance import brow_density
    from fxgen.face.ict import ict_head

    assert hair.hair_groups(head) == ()
    assert hair.strands_at(head).n_strands == 0
    assert hair.hair_groups(ict3) == hair.DEFAULT_GROUPS
    assert brow_density(ict3) is None  # brows are hair, not paint
    assert brow_density(head) is not None
    lashes = ict_head(seed=3, hair=("lashes",))
    assert hair.hair_groups(lashes) == ("lashes",)
    assert brow_density(lashes) is not None
    assert lashes.fingerprint() != ict3.fingerprint()  # the hair is part of the face's id
    assert hair.hair_groups(ict_head(seed=3, hair=())) == ()
    with pytest.raises(InputError, match="unknown hair group 'fur'"):
        ict_head(seed=3, hair=("brows", "fur"))


def test09b_the_spec_names_the_hair():
    from fxgen.errors import InputError
    from fxgen.spec._base import validate
    from fxgen.spec.face import FaceSpec, resolve_face

    spec = validate(FaceSpec, {"seed": 3, "hair": ["brows"]}, "s.toml", "face")
    assert resolve_face(spec, ".", "s.toml")[1]["hair"] == ["brows"]
    assert resolve_face(FaceSpec(), ".", "s.toml")[1]["hair"] == ["brows", "lashes", "scalp"]
    with pytest.raises(InputError, match="key 'face.hair.0'"):
        validate(FaceSpec, {"hair": ["fur"]}, "s.toml", "face")
    with pytest.raises(InputError, match="procedural head and user meshes have none"):
        validate(FaceSpec, {"model": "procedural", "hair": ["brows"]}, "s.toml", "face")


def test10_select_and_offsets(strands):
    total = sum(strands.select(g).n_strands for g in strands.groups)
    assert total == strands.n_strands
    assert strands.offsets[0] == 0 and strands.offsets[-1] == len(strands.points)
    assert (np.diff(strands.offsets) >= 2).all()
    assert strands.select("scalp").n_strands == 0


@pytest.mark.slow
def test11_scalp_hair_outside_the_skin(ict3):
    s = hair.strands_at(ict3, ("scalp",))
    assert 20000 <= s.n_strands <= 40000 and np.isfinite(s.points).all()
    fore = ict3.landmarks["forehead_center"]
    roots = s.roots()
    front = roots[:, 2] > fore[2] - 20.0
    assert (roots[front, 1] > fore[1] + 15.0).all()  # above the hairline in front
    pick = np.flatnonzero(s.strand_of_point() % 10 == 0)
    depth = penetration_depth(ict3.skin, s.points[pick], vertex_faces=ict3.skin_vertex_faces())
    assert depth.max() < 1e-9
