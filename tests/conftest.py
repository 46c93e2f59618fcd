"""What every test may use: an isolated face cache, the built-in head built once per run, and
Mitsuba variants that skip cleanly where this machine lacks them.

Two runs. ``python -m pytest -q`` is the fast run a developer makes while working (under two
minutes on 2 cores): every module's tests on small inputs, without the tests marked ``slow``.
``python -m pytest -q --full`` is the whole suite (the README's test command and CI's): every
render, every example against its reference, the worker pools and Dask, Blender and Chromium
where they are installed. Marks: ``render`` (renders with Mitsuba, small images) and ``slow``
(seconds to minutes each: the full run only).
"""

import os

import pytest


def pytest_addoption(parser):
    parser.addoption("--full", action="store_true", default=False,
                     help="run the whole suite, the tests marked slow included (the README's "
                          "test command and CI); without it the fast run deselects them")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--full") or config.getoption("markexpr"):
        return
    slow = [item for item in items if item.get_closest_marker("slow")]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if not item.get_closest_marker("slow")]


def pytest_report_header(config):
    if config.getoption("--full"):
        return "fxgen: the full suite (--full)"
    return "fxgen: the fast run (tests marked slow deselected; --full runs them)"


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    """Every test run uses its own face cache, never the user's (shared by the whole run, so a
    head is built once)."""
    os.environ["FXGEN_CACHE_DIR"] = str(tmp_path_factory.mktemp("fxgen-cache"))
    yield


@pytest.fixture(scope="session")
def head():
    """The built-in head (``procedural_head()``, default parameters), built once per run: for
    every test that only needs a face."""
    from fxgen.face.procedural import procedural_head

    return procedural_head()


def _usable(name: str) -> str | None:
    """Why Mitsuba variant ``name`` cannot run here, or None."""
    import mitsuba as mi

    from render import variants

    if name not in mi.variants():
        return f"Mitsuba variant {name} is not compiled into this Mitsuba"
    if name.startswith("cuda") and not variants.cuda_available():
        return f"Mitsuba variant {name} needs a CUDA GPU"
    if name.startswith("llvm"):
        ok, why = variants.llvm_usable(variants.llvm_info())
        if not ok:
            return f"Mitsuba variant {name} cannot run: {why}"
    return None


@pytest.fixture(scope="session")
def variant():
    """The variant ``auto`` picks here, set once for the render tests."""
    from render.variants import use_variant

    return use_variant("auto").variant


@pytest.fixture(params=["scalar_rgb", "llvm_ad_rgb"])
def any_variant(request):
    """Each of fxgen's CPU variants in turn (skipped where it cannot run), set for the test and
    the previous one restored after."""
    import mitsuba as mi

    why = _usable(request.param)
    if why:
        pytest.skip(why)
    before = mi.variant()
    mi.set_variant(request.param)
    yield request.param
    if before:
        mi.set_variant(before)


@pytest.fixture
def scalar_variant():
    """``scalar_rgb``, or a skip where it is not compiled in (the variant is not set: for child
    processes)."""
    why = _usable("scalar_rgb")
    if why:
        pytest.skip(why)
    return "scalar_rgb"
