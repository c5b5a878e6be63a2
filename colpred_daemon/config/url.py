"""MAVLink connection URLs (MAVSDK's forms), parsed and checked before anything opens them.

    udpin://HOST:PORT    listen (HOST 0.0.0.0 = any; ``udp://`` is the older spelling)
    udpout://HOST:PORT   send to the autopilot first
    tcpin://HOST:PORT    listen for a TCP client; tcpout://HOST:PORT (or tcp://) connect
    serial:///dev/ttyACM0:921600   device path and baud rate
"""
from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

SCHEMES = ("udp", "udpin", "udpout", "tcp", "tcpin", "tcpout", "serial")
_HOSTNAME = re.compile(r"^(?=.{1,253}$)([A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)"
                       r"(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$")


@dataclass(frozen=True)
class ConnectionUrl:
    scheme: str  # normalized: udpin, udpout, tcpin, tcpout, serial
    host: str = ""  # udp/tcp
    port: int = 0
    device: str = ""  # serial
    baud: int = 0

    @property
    def listens(self) -> bool:
        return self.scheme in ("udpin", "tcpin")


def parse_url(url: str) -> ConnectionUrl:
    """ValueError (one line, saying what is expected) for anything that is not a valid URL."""
    if not isinstance(url, str) or "://" not in url:
        raise ValueError(f"expected SCHEME://..., with SCHEME one of {', '.join(SCHEMES)}, "
                         f"got {url!r}")
    scheme, rest = url.split("://", 1)
    if scheme not in SCHEMES:
        raise ValueError(f"scheme {scheme!r} is not one of {', '.join(SCHEMES)} (in {url!r})")
    if scheme == "serial":
        device, sep, baud = rest.rpartition(":")
        if not sep or not device.startswith("/") or len(device) < 2:
            raise ValueError(f"expected serial:///dev/DEVICE:BAUD, got {url!r}")
        if not baud.isdigit() or int(baud) <= 0:
            raise ValueError(f"baud rate {baud!r} is not a positive integer (in {url!r})")
        return ConnectionUrl("serial", device=device, baud=int(baud))
    host, sep, port = rest.rpartition(":")
    if not sep:
        raise ValueError(f"expected {scheme}://HOST:PORT, got {url!r}")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"port {port!r} is not a number in 1..65535 (in {url!r})")
    norm = {"udp": "udpin", "tcp": "tcpout"}.get(scheme, scheme)
    if host == "" and norm == "udpin":
        host = "0.0.0.0"  # MAVSDK's udp://:PORT
    if not _valid_host(host):
        raise ValueError(f"host {host!r} is not an IPv4 address or a host name (in {url!r})")
    return ConnectionUrl(norm, host=host, port=int(port))


def _valid_host(host: str) -> bool:
    try:
        ipaddress.IPv4Address(host)
        return True
    except ValueError:
        return bool(_HOSTNAME.match(host)) and not host.replace(".", "").isdigit()
