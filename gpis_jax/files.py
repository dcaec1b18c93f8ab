"""Writing result files: atomically (temp file + rename), never silently over an existing result."""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from gpis_jax.errors import OutputError, ResultExistsError


def check_writable(out_dir: str | Path, names, force: bool) -> Path:
    """Refuse (ResultExistsError) if any of ``names`` exists in ``out_dir`` unless ``force``.

    Call this BEFORE doing the work, so a refusal costs nothing; the directory itself is created
    only when the files are written (:func:`write_all`), so a failed run leaves nothing behind."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ResultExistsError(f"--out {out} exists and is not a directory")
    check_creatable(out)
    existing = [name for name in names if (out / name).exists()]
    if existing and not force:
        raise ResultExistsError(
            f"{out} already holds {', '.join(existing)}; pass --force to overwrite, or choose another --out"
        )
    return out


def check_creatable(out_dir: str | Path) -> None:
    """Refuse (:class:`OutputError`) a directory that could not be made or written: its nearest
    existing ancestor must be a directory with write and search permission (``os.access``; root
    passes the permission test, so only the not-a-directory case is caught for root)."""
    out = Path(out_dir).absolute()
    ancestor = out
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"--out {out_dir}: cannot create it, {ancestor} is a file, not a directory; "
                          "choose an --out inside a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        what = "it" if ancestor == out else f"it inside {ancestor}"
        raise OutputError(f"--out {out_dir}: cannot write {what} (no write permission); "
                          "choose an --out in a writable directory")


def _file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give a new file: 0o666 minus the process umask
    (``mkstemp`` alone makes 0600 files that other users and tools on a shared machine cannot read)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _atomic_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(handle, _file_mode())
        with os.fdopen(handle, "wb") as file:
            file.write(data)
        os.replace(temp, path)
    except BaseException:
        if os.path.exists(temp):
            os.unlink(temp)
        raise


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if np.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def json_bytes(payload: dict) -> bytes:
    """JSON text of ``payload`` (numpy values converted, non-finite floats as null)."""
    return (json.dumps(_jsonable(payload), indent=2, sort_keys=False) + "\n").encode()


def npz_bytes(arrays: dict) -> bytes:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


def figure_bytes(figure) -> bytes:
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=120, bbox_inches="tight")
    plt.close(figure)
    return buffer.getvalue()


def write_all(out_dir: Path, files: dict[str, bytes]) -> list[Path]:
    """Write every ``name -> bytes`` atomically; all are prepared first, so nothing is half-written."""
    paths = []
    for name, data in files.items():
        path = Path(out_dir) / name
        _atomic_bytes(path, data)
        paths.append(path)
    return paths
