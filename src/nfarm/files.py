"""Atomic file writing and guarded JSON reading, shared by every module that does I/O."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.errors import InputError

MAX_JSON_BYTES = 512 * 1024 * 1024  # refuse absurd files before parsing them


def atomic_write(path: str | os.PathLike, write: Callable[[Any], None], mode: str = "w") -> Path:
    """Write a file through ``write(fileobj)`` into a temporary sibling, then rename.

    A failure or an interrupt leaves any existing file at ``path`` untouched.
    """
    path = Path(path)
    if path.parent != Path(""):
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; outputs get the usual permissions
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if "b" not in mode else {})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_json(path: str | os.PathLike, data: Any, indent: int | None = None) -> Path:
    """Write ``data`` as JSON atomically; floats keep full precision (repr)."""

    def dump(f: Any) -> None:
        json.dump(data, f, indent=indent, allow_nan=False)
        f.write("\n")

    return atomic_write(path, dump)


def read_json(path: str | os.PathLike) -> Any:
    """Parse a JSON file, turning every way it can be bad into an InputError."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_JSON_BYTES:
            raise InputError(f"{path}: file is too large ({size} bytes)")
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a file") from None
    except PermissionError:
        raise InputError(f"{path}: permission denied") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    if not text.strip():
        raise InputError(f"{path}: file is empty")
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise InputError(f"{path}: JSON nested too deeply") from None
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def _reject_constant(name: str) -> None:
    raise InputError(f"non-standard JSON constant {name}")


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> Path:
    """Write arrays plus a JSON ``meta`` record as one ``.npz`` file, atomically."""
    payload = {**arrays, "meta": np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)}
    return atomic_write(path, lambda f: np.savez(f, **payload), mode="wb")


def read_npz(path: str | os.PathLike, kind: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays and the JSON meta record of a file :func:`write_npz` wrote; never unpickles."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise InputError(f"{path}: no such {kind} file") from None
    except Exception as exc:  # numpy, zipfile and zlib each raise their own on bad files
        raise InputError(f"{path}: not an nfarm {kind} file ({type(exc).__name__})") from None
    if "meta" not in arrays:
        raise InputError(f"{path}: {kind} file lacks its metadata")
    try:
        meta = json.loads(arrays.pop("meta").astype(np.uint8).tobytes().decode("utf-8"))
    except (ValueError, TypeError, UnicodeDecodeError):
        raise InputError(f"{path}: {kind} metadata is not JSON") from None
    if not isinstance(meta, dict):
        raise InputError(f"{path}: {kind} metadata must be a JSON object")
    return arrays, meta
