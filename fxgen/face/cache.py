"""On-disk cache of procedural heads: one ``.npz`` per parameter set, written atomically."""

from __future__ import annotations

import hashlib
import json
import os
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
