"""On-disk caches: procedural heads (one ``.npz`` per parameter set) and the slow values
derived from a face (:func:`stored`), written atomically."""

from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from fxgen.fileio import atomic_path


def cache_dir() -> Path:
    """``$FXGEN_CACHE_DIR`` if set, else ``~/.cache/fxgen``."""
    env = os.environ.get("FXGEN_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "fxgen"


def cache_key(params: dict, version: int) -> str:
    """A hash of the geometry version and the (sorted) parameter values."""
    items = {k: repr(float(v)) for k, v in sorted(params.items())}
    blob = json.dumps({"version": int(version), "params": items}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def cache_path(key: str) -> Path:
    return cache_dir() / f"procedural_head_{key}.npz"


def save(path: Path, arrays: dict) -> None:
    """Write ``arrays`` to ``path`` atomically (temporary file in the same folder + replace)."""
    with atomic_path(Path(path)) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def load(path: Path):
    """The arrays stored at ``path``, or ``None`` if it is missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception:  # corrupt or truncated file: ignore it, the caller rebuilds
        return None


# -- what a face's builders derive from it, kept across runs --------------------------------------

#: Bumped to drop every stored derived value at once.
DERIVED_VERSION = 1


@lru_cache(maxsize=1)
def code_digest() -> str:
    """A hash of the code that derives values from faces (every module of ``fxgen`` and of
    ``render``) and of the numeric libraries' versions: a stored value is used only by the
    very code that stored it."""
    import importlib.util

    h = hashlib.sha256(str(DERIVED_VERSION).encode())
    for pkg in ("fxgen", "render"):
        spec = importlib.util.find_spec(pkg)
        if spec is None or not spec.submodule_search_locations:
            continue
        for root in spec.submodule_search_locations:
            for path in sorted(Path(root).rglob("*.py")):
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
    for lib in ("numpy", "scipy", "trimesh", "skimage"):
        try:
            mod = __import__(lib)
            h.update(f"{lib}={getattr(mod, '__version__', '?')}".encode())
        except ImportError:
            h.update(f"{lib}=none".encode())
    return h.hexdigest()[:24]


def face_digest(face) -> str:
    """A hash of ``face``'s geometry and look (:meth:`~fxgen.face.model.Face.fingerprint`),
    computed once per face object."""
    return face.memo(("face_digest",), lambda: hashlib.sha256(
        json.dumps(face.fingerprint(), sort_keys=True).encode()).hexdigest()[:32])


def stored(face, name: str, key, build):
    """``build()`` for ``face``, kept on disk (``$FXGEN_CACHE_DIR/derived/``) and read back by
    later runs: for the slow values a face's builders derive from its rest shape (hair
    layouts, eye textures). ``key`` (JSON-able) says what else the value depends on. The value
    may be None, a number, a string, an array, or tuples, lists, dicts (string keys) and
    dataclasses of those; arrays come back bit for bit, read-only. Anything unreadable is
    built again; a cache that cannot be written is skipped."""
    blob = json.dumps({"name": name, "key": key, "face": face_digest(face),
                       "code": code_digest()}, sort_keys=True, default=str)
    digest = hashlib.sha256(blob.encode()).hexdigest()[:32]
    path = cache_dir() / "derived" / f"{name}_{digest}.npz"
    data = load(path)
    if data is not None:
        try:
            return _decode(json.loads(bytes(data.pop("__skeleton__")).decode()), data)
        except Exception:  # a truncated or foreign file: build again
            pass
    value = build()
    arrays: dict = {}
    skeleton = _encode(value, arrays, "v")
    try:
        save(path, {**arrays, "__skeleton__": np.frombuffer(json.dumps(skeleton).encode(),
                                                             np.uint8)})
    except OSError:
        pass
    return value


def _encode(value, arrays: dict, path: str):
    import dataclasses

    if value is None:
        return None
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise TypeError(f"{path}: object arrays are not stored")
        arrays[path] = value
        return {"a": path}
    if isinstance(value, (bool, int, float, str, np.integer, np.floating, np.bool_)):
        return {"s": value.item() if isinstance(value, np.generic) else value}
    if isinstance(value, (tuple, list)):
        tag = "t" if isinstance(value, tuple) else "l"
        return {tag: [_encode(v, arrays, f"{path}.{i}") for i, v in enumerate(value)]}
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise TypeError(f"{path}: only string keys are stored")
        return {"d": {k: _encode(v, arrays, f"{path}.{k}") for k, v in value.items()}}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        cls = type(value)
        return {"c": f"{cls.__module__}:{cls.__qualname__}",
                "f": {f.name: _encode(getattr(value, f.name), arrays, f"{path}.{f.name}")
                      for f in dataclasses.fields(value)}}
    raise TypeError(f"{path}: cannot store a {type(value).__name__}")


def _decode(node, arrays: dict):
    import importlib

    if node is None:
        return None
    if "a" in node:
        a = np.asarray(arrays[node["a"]])
        a.setflags(write=False)
        return a
    if "s" in node:
        return node["s"]
    if "t" in node:
        return tuple(_decode(v, arrays) for v in node["t"])
    if "l" in node:
        return [_decode(v, arrays) for v in node["l"]]
    if "d" in node:
        return {k: _decode(v, arrays) for k, v in node["d"].items()}
    module, qualname = node["c"].split(":")
    cls = importlib.import_module(module)
    for part in qualname.split("."):
        cls = getattr(cls, part)
    return cls(**{k: _decode(v, arrays) for k, v in node["f"].items()})
