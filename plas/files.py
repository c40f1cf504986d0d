"""The files plas reads back (checkpoints, CVAEs, summary.json, train_log rows): written atomically with a
checksum, verified before anything in them is used, and loaded as data only (tensors, numbers, strings).

Torch files are ordinary `torch.save` zips whose zip comment is `plas-sha256:<hex>`, the sha256 of the file as
torch wrote it: `torch.load` and zip tools read them as usual, and plas checks every byte before unpickling.
JSON objects carry their checksum in a `sha256` key (over the object's canonical JSON without it). Files
written before plas kept checksums are read as before (a torch zip's CRC-32s are still checked)."""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import pickle
import stat
import zipfile
from pathlib import Path

import torch

from plas.utils import atomic_write_bytes, atomic_write_json

CHECKSUM = "sha256"  # the key of a JSON object's checksum
_TAG = b"plas-sha256:"
_END = b"PK\x05\x06"  # a zip's end-of-central-directory record: the last 22 bytes, plus its comment
_COMMENT = len(_TAG) + 64
TORCH_LIMIT = 2**34  # a size no policy file reaches (16 GiB): only devices and endless files are refused
# the largest JSON object plas reads back (a summary is a few KB, a baseline cache a few MB)
JSON_LIMIT = 16 * 2**20


class FileProblem(Exception):
    """A file plas will not use; str() is one line naming the file and the reason."""

    def __init__(self, path: Path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = Path(path), reason


class DamagedFile(FileProblem):
    """Empty, truncated, garbage or changed since plas wrote it: never used (the caller discards it)."""


class UnsafeFile(FileProblem):
    """An intact file that holds more than data: unpickling it would create objects or call functions named
    inside it, i.e. run code. Refused, never loaded."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# ---- torch files -------------------------------------------------------------------------------------
def torch_bytes(obj) -> bytes:
    """`torch.save(obj)`'s bytes with their sha256 as the zip comment."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    data = buf.getvalue()
    if data[-22:-18] != _END or data[-2:] != b"\0\0":  # torch writes no comment: the record ends the file
        raise RuntimeError("torch.save wrote a zip layout plas does not know; cannot add its checksum")
    tag = _TAG + _sha256(data).encode()
    return data[:-2] + len(tag).to_bytes(2, "little") + tag


def save_torch(obj, path: Path, previous: Path | None = None) -> None:
    """Atomically write `obj` with its checksum (keeping the replaced file as `previous`, if given)."""
    data = torch_bytes(obj)
    atomic_write_bytes(path, lambda f: f.write(data), previous=previous)


def _verify_torch(path: Path, data: bytes) -> bool:
    """True: the checksum matches; False: a torch zip without one whose members pass their CRC-32s (written
    before plas kept checksums). Raises DamagedFile."""
    if not data:
        raise DamagedFile(path, "empty file")
    n = _COMMENT
    tail, end = data[-n:], data[-n - 22:-n]
    if (len(data) > n + 22 and tail[:len(_TAG)] == _TAG and end[:4] == _END
            and end[-2:] == n.to_bytes(2, "little")):
        if _sha256(data[:-n - 2] + b"\0\0") != tail[len(_TAG):].decode("ascii", "replace"):
            raise DamagedFile(path, "checksum mismatch (the file changed since it was written: bit-flipped "
                                    "or overwritten)")
        return True
    if data[-22:-18] != _END or data[-2:] != b"\0\0":
        raise DamagedFile(path, f"truncated or not a torch file ({len(data)} bytes, no end record)")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            bad = z.testzip()
    except Exception as e:  # zipfile raises several types for a broken directory
        raise DamagedFile(path, f"not a readable zip ({type(e).__name__}: {e})") from None
    if bad is not None:
        raise DamagedFile(path, f"its part {bad!r} fails its CRC-32 (bit-flipped)")
    return False


def check_torch(path: Path) -> None:
    """Verify a torch file's bytes without loading it: DamagedFile (or OSError) if it is not as plas wrote
    it."""
    _verify_torch(path, read_bytes(path, TORCH_LIMIT))


def load_torch(path: Path, map_location=None) -> tuple[object, bool]:
    """The object in a torch file and whether it carried plas's checksum. The bytes are verified first, then
    unpickled with weights_only=True (tensors, numbers, strings and containers of them only). Raises
    DamagedFile or UnsafeFile (OSError for a file that cannot be read at all)."""
    data = Path(path).read_bytes()
    checked = _verify_torch(path, data)
    try:
        obj = torch.load(io.BytesIO(data), map_location=map_location, weights_only=True)
    except pickle.UnpicklingError:  # intact bytes, so what they hold was put there: refuse, never retry
        raise UnsafeFile(path, "holds more than tensors, numbers and strings (loading it could run code "
                               "named inside it); refused: delete it if you do not know where it came "
                               "from") from None
    except Exception as e:
        raise DamagedFile(path, f"unreadable ({type(e).__name__}: {str(e).splitlines()[0][:200]})") from None
    return obj, checked


def set_aside(path: Path) -> Path | None:
    """Rename a damaged file to `<name>.damaged` (kept for inspection, never read again). None where it cannot
    be renamed (a read-only folder): it stays, and is detected again next time."""
    aside = path.with_name(path.name + ".damaged")
    try:
        path.replace(aside)
    except OSError:
        return None
    return aside


# ---- reading a small file ------------------------------------------------------------------------------
_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def read_bytes(path: Path, limit: int) -> bytes:
    """The bytes of a regular file (or a link to one) of at most `limit` bytes. Anything else is refused
    before a byte is read (DamagedFile): a directory, a named pipe or a device (a read could wait forever or
    never end, /dev/zero), a larger file, a link to nothing or a loop of links. OSError where it cannot be
    opened (FileNotFoundError: nothing at the path)."""
    try:  # O_NONBLOCK: opening a named pipe does not wait for a writer
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise DamagedFile(path, "a loop of symbolic links") from None
        if isinstance(e, FileNotFoundError) and os.path.islink(path):
            raise DamagedFile(path, f"a symbolic link to {os.readlink(path)}, which does not exist") from None
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = next((what for test, what in _KINDS if test(st.st_mode)), "not a regular file")
            raise DamagedFile(path, f"{kind}, not a file")
        if st.st_size > limit:
            raise DamagedFile(path, f"{st.st_size} bytes, more than the {limit} plas reads from such a file")
        chunks, size = [], 0
        while size <= limit:  # the file may grow while it is read: never read more than limit + 1 bytes
            chunk = os.read(fd, min(limit + 1 - size, 2**20))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit:
            raise DamagedFile(path, f"more than the {limit} bytes plas reads from such a file")
        return b"".join(chunks)
    finally:
        os.close(fd)


def read_text(path: Path, limit: int) -> str:
    """read_bytes as UTF-8 text; DamagedFile for bytes that are not UTF-8."""
    try:
        return read_bytes(path, limit).decode("utf-8")
    except UnicodeDecodeError as e:
        raise DamagedFile(path, f"not UTF-8 text (byte {e.start})") from None


# ---- JSON ----------------------------------------------------------------------------------------------
def json_kind(value) -> str:
    """What a JSON value is, as JSON names it ('an array', 'a string', ...)."""
    if isinstance(value, bool) or value is None:
        return json.dumps(value)
    kinds = {dict: "an object", list: "an array", str: "a string", int: "a number", float: "a number"}
    return next((k for t, k in kinds.items() if isinstance(value, t)), type(value).__name__)


def json_checksum(obj: dict) -> str:
    return _sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode())


def write_json(obj: dict, path: Path) -> None:
    """Atomically write a JSON object with its checksum (the `sha256` key)."""
    atomic_write_json({**obj, CHECKSUM: json_checksum(obj)}, path)


def verified(obj: dict, where) -> dict:
    """A JSON object read back, without its checksum; DamagedFile if the checksum does not match. An object
    without one (written before plas kept checksums) is returned as it is."""
    if CHECKSUM not in obj:
        return obj
    body = {k: v for k, v in obj.items() if k != CHECKSUM}
    if obj[CHECKSUM] != json_checksum(body):
        raise DamagedFile(where, "checksum mismatch (the file changed since it was written)")
    return body


def read_json(path: Path, limit: int = JSON_LIMIT) -> dict:
    """A JSON object written by write_json, verified. Raises DamagedFile (also for anything read_bytes
    refuses; OSError where it cannot be read)."""
    data = read_bytes(path, limit)
    if not data.strip():
        raise DamagedFile(path, "empty file")
    try:
        obj = json.loads(data)
    except (ValueError, RecursionError):  # JSONDecodeError, UnicodeDecodeError; arrays nested thousands deep
        raise DamagedFile(path, "not valid JSON (truncated or garbage)") from None
    if not isinstance(obj, dict):
        raise DamagedFile(path, f"not a JSON object ({json_kind(obj)})")
    return verified(obj, path)


def json_line(row: dict) -> str:
    """One line of a JSON-lines file, with a short checksum (16 hex digits of sha256) in the row."""
    return json.dumps({**row, CHECKSUM: json_checksum(row)[:16]}) + "\n"


def parse_json_line(line: str) -> dict | None:
    """A row written by json_line, without its checksum; None when the line is damaged (not JSON, not an
    object, or its checksum does not match). A row without a checksum is returned as it is."""
    try:
        row = json.loads(line)
    except ValueError:
        return None
    if not isinstance(row, dict):
        return None
    if CHECKSUM not in row:
        return row
    body = {k: v for k, v in row.items() if k != CHECKSUM}
    return body if row[CHECKSUM] == json_checksum(body)[:16] else None
