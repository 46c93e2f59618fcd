"""Animation: in-place updates equal rebuilt scenes, topology changes, flat memory, a GIF."""

import numpy as np
import pytest
import trimesh

from _stand_ins import CLOSE_CAMERA, drop, egg, stimulus
from cli.jobs import animate
from fxgen.frames import Frame


class GrowingDrop:
    """The egg breathing, and a drop on it that grows and changes mesh resolution at t = 0.5."""

    def __init__(self, face):
        self.face = face

    def at(self, t):
        v = self.face.skin.vertices * (1.0 + 0.01 * np.sin(3.0 * t))
        face = self.face.with_skin_vertices(v)
        r = 3.0 + 2.0 * t
        mesh = trimesh.creation.icosphere(2 if t < 0.5 else 3, radius=r)
        tear = trimesh.Trimesh(mesh.vertices + [0.0, 0.0, 91.5 + r], mesh.faces, process=False)
        return Frame(t, face, (("drop", tear),), np.full(len(v), min(t, 1.0), np.float32))


def _drop_stimulus(tmp_path, size, spp):
    """The egg and a stimulus with a user's drop mesh (animated by a source)."""
    face = egg(4)
    drop_path = tmp_path / "d.ply"
    drop([0, 0, 95], 3.0).export(drop_path)
    stim = stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": str(drop_path)},),
                    camera=CLOSE_CAMERA, render={"resolution": [size, size], "spp": spp})
    return face, stim


@pytest.mark.slow
def test01_inplace_frames_equal_rebuilt_frames_and_memory_stays_flat(tmp_path, variant):
    import imageio.v3 as iio

    face, stim = _drop_stimulus(tmp_path, 32, 4)
    times = np.linspace(0.0, 1.0, 30)
    src = GrowingDrop(face)
    live = animate(stim, tmp_path / "inplace", times=times, source=src)
    assert live.rebuilds == 1  # loaded once; the drop's vertex count changed in place
    assert live.gif.is_file() and len(iio.imread(live.gif, index=None)) == 30
    import imageio.v2 as iio2

    reader = iio2.get_reader(str(live.movie), format="FFMPEG")  # streamed frame by frame
    assert reader.count_frames() == 30
    reader.close()
    rss = [s.rss_mb for s in live.stats]
    assert rss[-1] - rss[5] < 40.0, rss
    picks = [0, 14, 15, 29]
    again = animate(stim, tmp_path / "rebuild", times=times[picks], source=src,
                    mode="rebuild", movie_files=False)
    for k, i in enumerate(picks):
        a = iio.imread(live.frames[i])
        b = iio.imread(again.frames[k])
        assert np.array_equal(a, b), i
    # The drop grows: frames differ over time.
    assert not np.array_equal(iio.imread(live.frames[0]), iio.imread(live.frames[29]))


class SinkingDrop(GrowingDrop):
    """A user's drop that the growing egg swallows after a few frames."""

    def at(self, t):
        geo = super().at(t)
        name, mesh = geo.tears[0]
        sunk = trimesh.Trimesh(mesh.vertices - [0.0, 0.0, 12.0 * t], mesh.faces, process=False)
        return Frame(t, geo.face, ((name, sunk),), geo.wetness)


def test02_a_user_tear_is_checked_on_every_frame_and_a_failure_leaves_nothing(tmp_path, variant):
    import pytest

    from fxgen.errors import InputError

    face, stim = _drop_stimulus(tmp_path, 16, 1)
    with pytest.raises(InputError, match="tear 'drop' intersects the skin"):
        animate(stim, tmp_path / "out", times=np.linspace(0.0, 1.0, 6), source=SinkingDrop(face))
    assert not (tmp_path / "out").exists()  # no frames, no half-written movie, no folder
