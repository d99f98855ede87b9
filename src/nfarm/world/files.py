"""Atomic file writing and guarded JSON and ``.npz`` reading, shared by every module that does I/O.

Readers turn every way a file can be bad (missing, not a regular file, too large,
truncated, not UTF-8, invalid or too deeply nested JSON, duplicate keys, pickled
objects) into an :class:`~nfarm.errors.InputError` naming the file; writers
replace an output only by a complete new one.
"""

from __future__ import annotations

import json
import math
import os
import stat
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.errors import InputError, NfarmError

MAX_JSON_BYTES = 512 * 1024 * 1024  # refuse absurd files before parsing them
MAX_NPZ_BYTES = 1024 * 1024 * 1024  # uncompressed arrays of one .npz file, all together
MAX_NPZ_ARRAYS = 64
MESSAGE_VALUE_CHARS = 60  # how much of an offending value an error message quotes


def short(value: Any, limit: int = MESSAGE_VALUE_CHARS) -> str:
    """``repr(value)`` cut to ``limit`` characters, for one-line error messages."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def atomic_write(path: str | os.PathLike, write: Callable[[Any], None], mode: str = "w") -> Path:
    """Write a file through ``write(fileobj)`` into a temporary sibling, then rename.

    A failure or an interrupt leaves any existing file at ``path`` untouched and
    no temporary file behind; an operating-system failure is an NfarmError.
    """
    path = Path(path)
    try:
        if path.parent != Path(""):
            path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise NfarmError(f"{path}: cannot write ({exc.strerror or type(exc).__name__})") from None
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; outputs get the usual permissions
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if "b" not in mode else {})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise NfarmError(f"{path}: cannot write ({exc.strerror or type(exc).__name__})") from None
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


def read_bytes(path: str | os.PathLike, limit: int, kind: str = "") -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; anything else is an InputError."""
    path = Path(path)
    check_file(path, limit, kind)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or type(exc).__name__})") from None
    if len(raw) > limit:
        raise InputError(f"{path}: file is too large (more than {limit} bytes)")
    return raw


def check_file(path: Path, limit: int, kind: str = "") -> None:
    """Refuse a path that is missing, not a regular file (a directory, a device), unreadable or too large."""
    what = f"{kind} file" if kind else "file"
    try:
        info = path.stat()
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or type(exc).__name__})") from None
    if stat.S_ISDIR(info.st_mode):
        raise InputError(f"{path}: is a directory, not a {what}")
    if not stat.S_ISREG(info.st_mode):
        raise InputError(f"{path}: not a regular file")
    if info.st_size > limit:
        raise InputError(f"{path}: {what} is too large ({info.st_size} bytes, at most {limit})")
    if not os.access(path, os.R_OK):
        raise InputError(f"{path}: permission denied")


def parse_json(raw: bytes) -> Any:
    """Parse UTF-8 JSON strictly: no NaN or Infinity, no duplicate keys; errors are InputErrors."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text (byte {exc.start})") from None
    if not text.strip():
        raise InputError("file is empty")
    try:
        return json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise InputError(f"invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise InputError("JSON nested too deeply") from None
    except InputError:
        raise
    except ValueError as exc:  # e.g. an integer with more digits than Python converts
        raise InputError(f"invalid JSON ({str(exc)[:80]})") from None


def read_json(path: str | os.PathLike) -> Any:
    """Parse a JSON file, turning every way it can be bad into an InputError naming the file."""
    raw = read_bytes(path, MAX_JSON_BYTES)
    try:
        return parse_json(raw)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def _reject_constant(name: str) -> None:
    raise InputError(f"non-standard JSON constant {name}")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set[str] = set()
        duplicate = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise InputError(f"duplicate key {short(duplicate)}")
    return out


def finite_json(value: Any) -> bool:
    """True when a parsed JSON value holds no float that is NaN or infinite (1e999 parses as inf)."""
    stack = [value]
    while stack:
        item = stack.pop()
        if isinstance(item, float) and not math.isfinite(item):
            return False
        if isinstance(item, dict):
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return True


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> Path:
    """Write arrays plus a JSON ``meta`` record as one ``.npz`` file, atomically."""
    text = json.dumps(meta, sort_keys=True, allow_nan=False)
    payload = {**arrays, "meta": np.frombuffer(text.encode(), dtype=np.uint8)}
    return atomic_write(path, lambda f: np.savez(f, **payload), mode="wb")


def read_npz(
    path: str | os.PathLike, kind: str, allowed: frozenset[str] | None = None
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The numeric arrays and the JSON meta record of a file :func:`write_npz` wrote.

    Never unpickles: the zip's members are checked before NumPy reads them (plain
    ``.npy`` arrays only, no Python objects, declared sizes that add up and stay
    below :data:`MAX_NPZ_BYTES`), then loaded with ``allow_pickle=False``.
    ``allowed`` names the arrays the file may hold besides ``meta``.
    """
    path = Path(path)
    check_file(path, MAX_NPZ_BYTES, kind)
    try:
        with zipfile.ZipFile(path) as archive:
            _check_members(archive, path, kind)
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except InputError:
        raise
    except zipfile.BadZipFile:
        raise InputError(f"{path}: not an nfarm {kind} file (not a .npz archive)") from None
    except Exception as exc:  # zipfile, zlib and numpy each raise their own on bad files
        raise InputError(f"{path}: not an nfarm {kind} file ({type(exc).__name__})") from None
    if "meta" not in arrays:
        raise InputError(f"{path}: {kind} file lacks its metadata")
    extra = sorted(set(arrays) - {"meta"} - (allowed if allowed is not None else set(arrays)))
    if extra:
        raise InputError(f"{path}: {kind} file holds unknown array(s) {short(extra)}")
    meta_array = arrays.pop("meta")
    if meta_array.dtype != np.uint8 or meta_array.ndim != 1:
        raise InputError(f"{path}: {kind} metadata must be JSON bytes")
    try:
        meta = parse_json(meta_array.tobytes())
    except InputError as exc:
        raise InputError(f"{path}: {kind} metadata: {exc}") from None
    if not isinstance(meta, dict):
        raise InputError(f"{path}: {kind} metadata must be a JSON object")
    if not finite_json(meta):
        raise InputError(f"{path}: {kind} metadata holds NaN or infinity")
    for name, value in arrays.items():
        if value.dtype.kind not in "fiu":
            raise InputError(f"{path}: array {name!r} must be real numbers, not dtype {value.dtype}")
    return arrays, meta


def _check_members(archive: zipfile.ZipFile, path: Path, kind: str) -> None:
    """Every member a plain ``.npy`` array of numbers whose header agrees with its size."""
    infos = archive.infolist()
    names = [info.filename for info in infos]
    if len(infos) > MAX_NPZ_ARRAYS or len(set(names)) != len(names):
        raise InputError(f"{path}: not an nfarm {kind} file ({len(infos)} members)")
    total = sum(info.file_size for info in infos)
    if total > MAX_NPZ_BYTES:
        raise InputError(f"{path}: {kind} file is too large ({total} bytes uncompressed, at most {MAX_NPZ_BYTES})")
    for info in infos:
        name = info.filename
        if not name.endswith(".npy"):
            raise InputError(f"{path}: member {short(name)} is not a .npy array")
        with archive.open(info) as f:
            try:
                version = np.lib.format.read_magic(f)
                read_header = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
                shape, _, dtype = read_header[version](f)
            except (ValueError, KeyError, SyntaxError, TypeError):
                raise InputError(f"{path}: member {short(name)} is not a .npy array") from None
            if dtype.hasobject:
                raise InputError(f"{path}: array {short(name[:-4])} holds Python objects (pickled data); refused")
            expected = math.prod(shape) * dtype.itemsize
            if info.file_size - f.tell() != expected:
                raise InputError(f"{path}: array {short(name[:-4])} is truncated or padded")
