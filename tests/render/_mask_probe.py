"""Run as a script: tear coverage, depth of egg + drop at 24x24 in the variant given."""
import sys

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])
import mitsuba as mi

mi.set_variant(sys.argv[1])
from _stand_ins import CLOSE_CAMERA, drop_in_front, egg, render_frame, stimulus, write_mesh  # noqa: E402
from render.masks import primary_aovs, tear_shapes_of  # noqa: E402

face = egg(3)
path = write_mesh(drop_in_front(face, 10.0, 5.0), sys.argv[2] + "/drop.ply")
stim = stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": path},),
                camera=CLOSE_CAMERA, render={"resolution": [24, 24], "spp": 4, "variant": sys.argv[1]})
_, sc = render_frame(stim, face)
a = primary_aovs(sc, tear_shapes_of(sc), subpixels=2)
np.savez(sys.argv[2] + f"/{sys.argv[1]}.npz", mask=a.tear_mask, depth=a.depth, normal=a.normal)
