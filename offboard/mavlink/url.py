"""Link URLs: the spellings pymavlink and MAVSDK accept (``udpin://``, ``udpout://``,
``tcp://``, ``tcpin://``, ``serial://``), parsed into a :class:`LinkUrl` (no I/O)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal, Optional


def one_line(text: object) -> str:
    return " ".join(str(text).split())


class LinkUrlError(ValueError):
    """A link URL that is not one of the accepted forms (one-line message)."""


# =========================================================================================
# URLs
# =========================================================================================

UrlKind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]

_URL_FORMS = (
    "expected udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT, tcpin://HOST:PORT, "
    "serial:///dev/PATH:BAUD (or pymavlink's udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
    "/dev/PATH,BAUD)"
)
_HOST_RE = re.compile(r"^[A-Za-z0-9](?:[A-Za-z0-9.\-_]*[A-Za-z0-9])?$")
DEFAULT_BAUD = 57600


@dataclass(frozen=True)
class LinkUrl:
    """A parsed link address. ``host``/``port`` for the network kinds, ``device``/``baud``
    for serial. ``udpin``/``tcpin`` listen on host:port; ``udpout``/``tcp`` send to it."""

    kind: UrlKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def pymavlink(self) -> str:
        """The string for ``mavutil.mavlink_connection``."""
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"

    def mavsdk(self) -> str:
        """The string for MAVSDK's ``add_any_connection`` (4.x spellings)."""
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        scheme = "tcpout" if self.kind == "tcp" else self.kind
        return f"{scheme}://{self.host}:{self.port}"

    def __str__(self) -> str:
        """As the user writes it (``tcp://`` for a TCP client, as the URL forms above)."""
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


def _bad_url(url: str, why: str) -> LinkUrlError:
    return LinkUrlError(one_line(f"bad URL {url!r}: {why}; {_URL_FORMS}"))


def _parse_port(url: str, text: str) -> int:
    if not text.isdigit():
        raise _bad_url(url, f"port {text!r} is not a number")
    port = int(text)
    if not 1 <= port <= 65535:
        raise _bad_url(url, f"port {port} is outside 1..65535")
    return port


def _parse_host_port(url: str, kind: UrlKind, rest: str) -> LinkUrl:
    if rest.count(":") != 1:
        raise _bad_url(url, "expected HOST:PORT after the scheme (IPv6 is not supported)")
    host, port_text = rest.split(":")
    port = _parse_port(url, port_text)
    if host == "":
        if kind in ("udpout", "tcp"):
            raise _bad_url(url, f"{kind} needs the host to send to")
        host = "0.0.0.0"
    if not _HOST_RE.match(host):
        raise _bad_url(url, f"host {host!r} is not a hostname or IPv4 address")
    if kind in ("udpout", "tcp") and host == "0.0.0.0":
        raise _bad_url(url, f"0.0.0.0 is not an address {kind} can send to")
    return LinkUrl(kind=kind, host=host, port=port)


def _parse_serial(url: str, device: str, baud_text: Optional[str]) -> LinkUrl:
    if not device.startswith("/") or device.endswith("/") or any(c.isspace() for c in device):
        raise _bad_url(url, f"serial device {device!r} is not an absolute path like /dev/ttyACM0")
    baud = DEFAULT_BAUD
    if baud_text is not None:
        if not baud_text.isdigit() or int(baud_text) <= 0:
            raise _bad_url(url, f"baud rate {baud_text!r} is not a positive number")
        baud = int(baud_text)
    return LinkUrl(kind="serial", device=device, baud=baud)


def parse_url(url: str) -> LinkUrl:
    """Parse a link URL in MAVSDK's or pymavlink's spelling; :class:`LinkUrlError` otherwise.

    MAVSDK: ``udpin://HOST:PORT``, ``udp://:PORT`` (= udpin on 0.0.0.0), ``udpout://HOST:PORT``,
    ``tcp://HOST:PORT`` or ``tcpout://``, ``tcpin://HOST:PORT``, ``serial:///dev/X[:BAUD]``.
    pymavlink: ``udpin:HOST:PORT``, ``udp:HOST:PORT`` (= udpin), ``udpout:HOST:PORT``,
    ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, ``/dev/X[,BAUD]``. A missing listen host means
    0.0.0.0; a missing baud rate means 57600.
    """
    if not isinstance(url, str):
        raise LinkUrlError(one_line(f"bad URL {url!r}: not a string; {_URL_FORMS}"))
    text = url.strip()
    if not text:
        raise _bad_url(url, "empty")
    if text.startswith("/"):  # pymavlink serial: /dev/ttyACM0[,921600]
        device, _, baud = text.partition(",")
        return _parse_serial(url, device, baud if "," in text else None)
    m = re.match(r"^([A-Za-z]+)(://|:)(.*)$", text)
    if m is None:
        raise _bad_url(url, "no scheme")
    scheme, sep, rest = m.group(1).lower(), m.group(2), m.group(3)
    if sep == "://":
        if scheme == "serial":
            if not rest.startswith("/"):
                raise _bad_url(url, "serial:// needs an absolute device path (serial:///dev/ttyACM0:57600)")
            device, colon, baud = rest.rpartition(":")
            if not colon:
                return _parse_serial(url, rest, None)
            return _parse_serial(url, device, baud)
        kinds: dict[str, UrlKind] = {
            "udpin": "udpin", "udp": "udpin", "udpout": "udpout",
            "tcp": "tcp", "tcpout": "tcp", "tcpin": "tcpin",
        }
    else:
        kinds = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpin": "tcpin"}
    if scheme not in kinds:
        raise _bad_url(url, f"unknown scheme {scheme + sep!r}")
    return _parse_host_port(url, kinds[scheme], rest)
