import pytest
import trimesh
from _stand_ins import drop_in_front, egg, write_mesh

from fxgen.face.model import Face, Part


@pytest.fixture(scope="module")
def face():
    """The egg stand-in face (``egg(4)``), built once per test module."""
    return egg(4)


@pytest.fixture(scope="module")
def drop_file(face, tmp_path_factory):
    """A PLY drop in front of the egg (``drop_in_front(face, 10, 5)``), once per test module."""
    return write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path_factory.mktemp("tears") / "drop.ply")


@pytest.fixture(scope="session")
def egg_face():
    """A small stand-in face: an egg-shaped skin and one cornea-like part."""
    skin = trimesh.creation.icosphere(subdivisions=4, radius=90.0)
    skin = trimesh.Trimesh(skin.vertices * [0.8, 1.2, 1.0], skin.faces, process=False)
    bead = trimesh.creation.icosphere(subdivisions=2, radius=8.0)
    bead.apply_translation([30.0, 20.0, 88.0])
    return Face(skin, {"nose_tip": [0.0, 0.0, 90.0]}, {"eye_l.cornea": Part(bead, "cornea")})
