"""Where presets live and how validation errors read: one place for both.

Presets are TOML files under ``scenes/`` (``$FXGEN_SCENES_DIR`` overrides the folder), one
sub-folder per kind: ``cameras``, ``lights``, ``render``, ``expressions``, ``tears``, ...
"""

from __future__ import annotations

import os
from pathlib import Path

from fxgen.errors import InputError


def scenes_dir() -> Path:
    """The presets folder: ``$FXGEN_SCENES_DIR``, else ``scenes/`` beside the packages."""
    env = os.environ.get("FXGEN_SCENES_DIR")
    path = Path(env) if env else Path(__file__).resolve().parents[1] / "scenes"
    if not path.is_dir():
        raise InputError(f"presets folder {path} does not exist (set FXGEN_SCENES_DIR)")
    return path


def preset_dir(kind: str) -> Path:
    """The folder of presets of ``kind`` (e.g. ``expressions``); an error if it is missing."""
    path = scenes_dir() / kind
    if not path.is_dir():
        raise InputError(f"{kind} presets folder {path} does not exist (set FXGEN_SCENES_DIR)")
    return path


def describe_validation_error(err, prefix: str = "") -> str:
    """A pydantic ``ValidationError`` as one line per key: ``key 'a.b': what (got value)``;
    ``prefix`` names the table the model was read from (``'camera'`` gives ``'camera.fov'``)."""
    parts = []
    for e in err.errors():
        key = ".".join(str(x) for x in (prefix, *e["loc"]) if x != "") or "(top level)"
        msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"]
        parts.append(f"key {key!r}: {msg} (got {e.get('input')!r})")
    return "; ".join(parts)


def read_toml(path) -> dict:
    """A TOML file as a dict; :class:`InputError` naming the file if missing or malformed."""
    import tomllib

    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as err:
        raise InputError(f"{path}: not readable: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{path}: not valid TOML: {err}") from None
