"""What every spec model shares: the base model, number types, TOML files, error messages.

Presets are TOML files under ``scenes/`` (``$FXGEN_SCENES_DIR`` overrides the folder), one
sub-folder per kind: ``cameras``, ``lights``, ``render``, ``expressions``, ``tears``.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, Strict, TypeAdapter, ValidationError

from fxgen.errors import InputError

#: A finite real number (an int is taken as a float; a bool or a string is refused).
Number = Annotated[float, Strict()]
#: An integer (a bool or a float is refused).
Integer = Annotated[int, Strict()]
#: A point or direction in millimetres.
Vec3 = tuple[Number, Number, Number]
#: A number >= 0.
NonNegative = Annotated[float, Strict(), Field(ge=0.0)]
#: A linear RGB colour (radiance or reflectance), each channel >= 0.
Color = tuple[NonNegative, NonNegative, NonNegative]
#: A seed of a random choice: Mitsuba and numpy take unsigned 32-bit seeds.
Seed = Annotated[int, Strict(), Field(ge=0, le=2**32 - 1)]


class Model(BaseModel):
    """Frozen, with unknown keys and non-finite numbers refused."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def scenes_dir() -> Path:
    """The presets folder: ``$FXGEN_SCENES_DIR``, else ``scenes/`` beside the packages."""
    env = os.environ.get("FXGEN_SCENES_DIR")
    path = Path(env) if env else Path(__file__).resolve().parents[2] / "scenes"
    if not path.is_dir():
        raise InputError(f"presets folder {path} does not exist (set FXGEN_SCENES_DIR)")
    return path


def preset_dir(kind: str) -> Path:
    """The folder of presets of ``kind`` (e.g. ``expressions``); an error if it is missing."""
    path = scenes_dir() / kind
    if not path.is_dir():
        raise InputError(f"{kind} presets folder {path} does not exist (set FXGEN_SCENES_DIR)")
    return path


def preset_names(kind: str, folder: Path | None = None) -> list[str]:
    """Names of the presets of ``kind`` (or in ``folder``), sorted."""
    folder = preset_dir(kind) if folder is None else Path(folder)
    return sorted(p.stem for p in folder.glob("*.toml"))


#: How messages name a preset of each kind (its folder under scenes/).
_KIND_NAMES = {"cameras": "camera", "lights": "light rig", "render": "render settings",
               "expressions": "expression", "tears": "tear", "studies": "study"}


def preset_path(kind: str, name_or_path) -> Path:
    """The file of a preset given by name (``scenes/<kind>/<name>.toml``) or by path (anything
    with a ``/`` or ending in ``.toml``); an unknown name lists the valid ones."""
    text = str(name_or_path)
    path = Path(text)
    if isinstance(name_or_path, os.PathLike) or path.suffix.lower() == ".toml" or "/" in text \
            or os.sep in text:
        if not path.is_file():
            raise InputError(f"{path}: no such {_KIND_NAMES.get(kind, kind)} file")
        return path
    path = preset_dir(kind) / f"{text}.toml"
    if not path.is_file():
        valid = ", ".join(preset_names(kind)) or "none"
        raise InputError(f"unknown {_KIND_NAMES.get(kind, kind)} preset {text!r}; valid: {valid}")
    return path


def read_toml(path) -> dict:
    """A TOML file as a dict; :class:`InputError` naming the file if missing or malformed."""
    import tomllib

    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, not a TOML file") from None
    except OSError as err:
        raise InputError(f"{path}: not readable: {err}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: not valid TOML: {err}") from None


def describe_validation_error(err: ValidationError, prefix: str = "", tags=()) -> str:
    """A pydantic ``ValidationError`` as one line: ``key 'a.b': what (got value)`` per problem.

    ``prefix`` names the table the model was read from (``'camera'`` gives ``'camera.fov'``);
    ``tags`` are a tagged union's tags, which pydantic puts first in a location but are no key.
    """
    parts = []
    for e in err.errors():
        loc = [str(x) for x in e["loc"]]
        if loc and loc[0] in tags:
            loc = loc[1:]
        key = ".".join(x for x in (prefix, *loc) if x != "") or "(top level)"
        msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        parts.append(f"key {key!r}: {msg} (got {e.get('input')!r})")
    return "; ".join(parts)


def validate(model, data, where: str, prefix: str = "", tags=()):
    """``data`` validated into ``model`` (a model class or a ``TypeAdapter``; ``tags``: its
    union's tags), or an :class:`InputError` that names ``where`` and the key."""
    try:
        if isinstance(model, TypeAdapter):
            return model.validate_python(data)
        return model.model_validate(data)
    except ValidationError as err:
        raise InputError(f"{where}: {describe_validation_error(err, prefix, tags)}") from None


def load_model(path, model: type[BaseModel]):
    """Read a TOML file into ``model``; :class:`InputError` naming the file and key if bad."""
    return validate(model, read_toml(path), str(path))


def merge(base: dict, overrides: dict | None) -> dict:
    """``base`` with ``overrides`` on top, one level deep: a table in both is merged key by key
    (the command line's ``--spp`` changes ``render.spp`` and keeps the rest of ``render``)."""
    out = dict(base)
    for key, value in (overrides or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def stable_hash(data: Any) -> str:
    """First 16 hex digits of SHA-256 of ``data`` as canonical JSON (sorted keys, no spaces)."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]



def existing_file(base_dir: Path, text: str, key: str, where: str, what: str) -> Path:
    """The file a spec names (a relative path is from ``base_dir``), or an :class:`InputError`
    naming ``where``, the key and what was expected."""
    path = Path(text)
    if not path.is_absolute():
        path = Path(base_dir) / path
    if not path.is_file():
        why = "is a folder" if path.is_dir() else "does not exist"
        raise InputError(f"{where}: key {key!r}: {what} {path} {why}")
    return path
