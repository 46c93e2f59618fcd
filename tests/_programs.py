"""Programs some tests need beyond Python's packages: headless Chromium, and a Python with
Blender's ``bpy``. Where one is missing its tests skip, saying what to install, unless CI's
``FXGEN_REQUIRE_CHROMIUM`` / ``FXGEN_REQUIRE_CYCLES`` says it was installed: then they fail."""

import os
import shutil

import pytest

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def _missing(why: str, required_by: str):
    if os.environ.get(required_by):
        pytest.fail(why)
    pytest.skip(why)


def chromium() -> str:
    """The path of a headless-capable Chromium (or a skip / failure naming what to install)."""
    for name in CHROMIUM_NAMES:
        if shutil.which(name):
            return shutil.which(name)
    _missing("no Chromium here (chromium / google-chrome on PATH; apt-get install -y chromium)",
             "FXGEN_REQUIRE_CHROMIUM")


def bpy_python() -> str:
    """A Python that has Blender's ``bpy`` 4.5 (``$FXGEN_CYCLES_PYTHON``; or a skip / failure
    saying how to make one)."""
    from render import cycles_scene

    exe, why = cycles_scene.find_python()
    if exe is None:
        _missing(why, "FXGEN_REQUIRE_CYCLES")
    return exe
