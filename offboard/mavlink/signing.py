"""MAVLink 2 signing keys and timestamps (no pymavlink here; the frames are signed in
``offboard.mavlink.link``).

The shared secret is 32 bytes, read from a key file only (never a command-line value,
never logged; only its SHA-256 fingerprint's first 8 hex digits are ever shown). A key
file holds either

- 64 hexadecimal digits (whitespace and a trailing newline ignored), or
- exactly 32 raw bytes.

A key file that the group or others may read (``mode & 0o077``) is refused, as ssh refuses
a private key: ``chmod 600 FILE``. Refusing rather than warning because a readable key lets
anyone on the machine command the vehicle.

Signing timestamps are 48-bit counts of 10 microseconds since 2015-01-01 00:00:00 UTC
(MAVLink 2 signing spec); :func:`signing_timestamp` converts a Unix time.
"""

from __future__ import annotations

import hashlib
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

KEY_LEN = 32
EPOCH_2015_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z
TIMESTAMP_UNITS_PER_S = 100_000  # 10 us
_HEX = set("0123456789abcdefABCDEF")


class SigningError(ValueError):
    """A key file that cannot be used (one line; never contains key material)."""


@dataclass(frozen=True)
class SigningKey:
    """The secret and where it came from. ``repr`` never shows the secret."""

    secret: bytes = field(repr=False)
    path: str = ""

    @property
    def fingerprint(self) -> str:
        """First 8 hex digits of SHA-256(secret): safe to log, enough to compare two ends."""
        return hashlib.sha256(self.secret).hexdigest()[:8]


def parse_key(data: bytes, origin: str = "key") -> bytes:
    """32 bytes from a key file's content (64 hex digits, or 32 raw bytes)."""
    text = None
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        pass
    if text is not None:
        compact = "".join(text.split())
        if compact and set(compact) <= _HEX:
            if len(compact) != 2 * KEY_LEN:
                raise SigningError(f"{origin}: a hex key must have {2 * KEY_LEN} hex digits "
                                   f"({KEY_LEN} bytes), found {len(compact)}")
            return bytes.fromhex(compact)
    if len(data) == KEY_LEN:
        return bytes(data)
    raise SigningError(f"{origin}: expected {2 * KEY_LEN} hex digits or exactly {KEY_LEN} raw bytes, "
                       f"found {len(data)} bytes that are neither")


def load_key(path: Union[str, Path], check_permissions: bool = True) -> SigningKey:
    """Read a key file; SigningError (one line) if it is missing, unreadable, too open,
    or not a 32-byte key."""
    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as exc:
        raise SigningError(f"key file {p}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningError(f"key file {p}: not a regular file")
    if check_permissions and os.name == "posix" and st.st_mode & 0o077:
        raise SigningError(f"key file {p}: readable by group or others (mode {stat.S_IMODE(st.st_mode):03o}); "
                           f"chmod 600 {p}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"key file {p}: {exc.strerror or exc}") from None
    return SigningKey(parse_key(data, f"key file {p}"), str(p))


def signing_timestamp(unix_s: float) -> int:
    """The MAVLink 2 signing timestamp (10 us units since 2015-01-01) of a Unix time."""
    return max(int((unix_s - EPOCH_2015_UNIX_S) * TIMESTAMP_UNITS_PER_S), 0)


def write_key(path: Union[str, Path], secret: bytes) -> None:
    """Write a hex key file with mode 600 (for tests and ``make``-style set-up)."""
    if len(secret) != KEY_LEN:
        raise SigningError(f"a key is {KEY_LEN} bytes, got {len(secret)}")
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secret.hex() + "\n")
    os.chmod(p, 0o600)
