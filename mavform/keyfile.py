"""Signing key files and the signing timestamp kept next to them (``KEY.ts``); I/O at the edge.

The pure signing (:mod:`mavform.link.signing`) never reads a clock or a file; the edges (``sitl/fleet.py``,
``mavform/supervisor/aio.py``) load the key here, start their timestamp at :func:`start_timestamp` and persist it
with :func:`save_timestamp` periodically and on a clean stop, so that a restart never signs with a timestamp it
already used, even when the wall clock has stepped back (MAVLink's signing rule: a timestamp must grow).

A key file holds the 32-byte secret key: raw (``mavform keygen`` writes 32 random bytes, mode 0600), or as 64
hex digits; any other text is a *passphrase* and the key is its SHA-256, as MAVProxy's ``signing key PASSPHRASE``
derives it (so a MAVProxy operator can hold the same key). Bytes that are none of these (not UTF-8, or with control
characters: a truncated or damaged copy of a key) are refused, not hashed as a passphrase.
"""

from __future__ import annotations

import hashlib
import logging
import os
import time
from pathlib import Path

from mavform.errors import MavformError
from mavform.link.signing import KEY_LEN, TICKS_PER_S, timestamp_of_unix_s

log = logging.getLogger(__name__)

#: at start the timestamp is max(saved + this, wall clock): covers what was signed after the last save
RESTART_MARGIN_S = 1.0
#: how often (wall seconds) the edges persist their timestamp while running
SAVE_PERIOD_S = 0.5


class KeyFileError(MavformError, ValueError):
    """A key file that cannot be written or read (the message names the file)."""


def generate_key(path, *, overwrite: bool = False) -> Path:
    """Write 32 random bytes (``os.urandom``) to ``path``, mode 0600 (created so, never readable by others);
    refuses an existing file unless ``overwrite``."""
    path = Path(path)
    if path.is_dir():
        raise KeyFileError(f"--out {path}: is a folder; give a file name (e.g. {path / 'mavform.key'})")
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise KeyFileError(f"--out {path}: exists (use --force to replace it)") from None
    except OSError as exc:
        raise KeyFileError(f"--out {path}: cannot create ({exc.strerror})") from None
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, os.urandom(KEY_LEN))
    finally:
        os.close(fd)
    return path


def check_key(path) -> None:
    """Raise what :func:`load_key` would for ``path`` (unreadable, empty), warning of nothing: for a command to
    refuse a bad ``--signing-key`` before it creates its run folder."""
    _key(Path(path))


def load_key(path) -> bytes:
    """The 32-byte key of a key file (raw, 64 hex digits, or a passphrase: see the module docstring)."""
    path = Path(path)
    key = _key(path)
    try:
        mode = path.stat().st_mode
    except OSError:
        mode = 0
    if mode & 0o077:
        log.warning("--signing-key %s: readable by others (mode %o); chmod 600 it", path, mode & 0o777)
    return key


def _key(path: Path) -> bytes:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise KeyFileError(f"--signing-key {path}: cannot read ({exc.strerror})") from None
    if len(data) == KEY_LEN:
        key = data
    else:
        text = data.strip()
        try:
            key = bytes.fromhex(text.decode("ascii")) if len(text) == 2 * KEY_LEN else b""
        except (UnicodeDecodeError, ValueError):
            key = b""
        if len(key) != KEY_LEN:
            if not text:
                raise KeyFileError(f"--signing-key {path}: empty (expected 32 bytes, 64 hex digits or a passphrase)")
            if not _is_text(text):
                raise KeyFileError(
                    f"--signing-key {path}: {len(data)} bytes that are not a key (32 bytes, or 64 hex digits) nor "
                    f"a text passphrase: a damaged or truncated copy of a key? (mavform keygen writes 32 bytes)")
            key = hashlib.sha256(text).digest()
    return key


def _is_text(data: bytes) -> bool:
    """UTF-8 without control characters (a tab allowed): what a passphrase typed into a file is; a binary key of
    the wrong length is not (its random bytes are almost never valid UTF-8)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return not any((ord(c) < 32 and c != "\t") or 0x7F <= ord(c) < 0xA0 for c in text)


def timestamp_path(key_path) -> Path:
    """Where the timestamp of ``key_path`` is kept: ``KEY.ts`` next to it."""
    key_path = Path(key_path)
    return key_path.with_name(key_path.name + ".ts")


def read_timestamp(key_path) -> int:
    """The saved timestamp (0 if none or unreadable)."""
    try:
        return int(timestamp_path(key_path).read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 0


def start_timestamp(key_path, unix_s: float | None = None) -> int:
    """The first timestamp of a signer using ``key_path``: max(saved + :data:`RESTART_MARGIN_S`, wall clock)."""
    wall = timestamp_of_unix_s(time.time() if unix_s is None else unix_s)
    saved = read_timestamp(key_path)
    return max(saved + int(RESTART_MARGIN_S * TICKS_PER_S), wall) if saved else wall


def save_timestamp(key_path, timestamp: int) -> bool:
    """Persist ``timestamp`` (the largest of it and the one saved: several signers may share a key on one host),
    atomically (a temporary file renamed). False, with one warning per file, if it cannot be written (a read-only
    secret mount): then only the wall clock protects a restart."""
    path = timestamp_path(key_path)
    value = max(int(timestamp), read_timestamp(key_path))
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(f"{value}\n")
        os.replace(tmp, path)
    except OSError as exc:
        if path not in _warned:
            _warned.add(path)
            log.warning("cannot save the signing timestamp to %s (%s): a restart relies on the wall clock", path,
                        exc.strerror)
        return False
    return True


_warned: set = set()
