"""Connection URLs: accept MAVSDK 4, legacy MAVSDK and pymavlink spellings; produce one canonical form.

Accepted (a listening host must be an IPv4 address; ``localhost`` is fine where the station connects out):

- ``udpin://127.0.0.1:14540`` and pymavlink's ``udpin:127.0.0.1:14540`` -> ``udpin://127.0.0.1:14540``
- ``udpin://:14540``, ``udp://:14540``, ``udp://0.0.0.0:14540`` -> ``udpin://0.0.0.0:14540``
- ``udpout://10.0.0.2:14580`` (or ``udpout:10.0.0.2:14580``) -> ``udpout://10.0.0.2:14580``
- ``tcpin://0.0.0.0:5760`` (the station listens), ``tcpout://10.0.0.2:5760`` (the station connects)
- ``serial:///dev/ttyUSB0:57600`` (pymavlink: ``/dev/ttyUSB0,57600``) -> ``serial:///dev/ttyUSB0:57600``

``udp://`` is MAVSDK 3's (and pymavlink's ``udp:``) *listen* form, so it becomes ``udpin``. Several vehicles may
share one connection (a radio, mavlink-router): they are told apart by system id (see ``relay.py``).
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

from groundstation.errors import LinkError

_URL = re.compile(r"^(?P<scheme>[a-z]+):(?://)?(?P<host>[^:/?]*):(?P<port>[^:/?]+)$")
_SERIAL = re.compile(r"^(?:serial:(?://)?)?(?P<device>/[^:,?]+)[:,](?P<baud>[^:,?/]+)$")
_LISTEN_SCHEMES = {"udpin": "udpin", "udp": "udpin", "tcpin": "tcpin"}
_SEND_SCHEMES = {"udpout": "udpout", "tcpout": "tcpout"}
BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000)
_EXPECTED = (
    "expected udpin://<ip>:<port>, udpin:<ip>:<port>, udpout://<host>:<port>, udp://:<port>, "
    "tcpin://<ip>:<port>, tcpout://<host>:<port> or serial:///dev/<device>:<baud>"
)


@dataclass(frozen=True)
class ConnectionUrl:
    """A validated connection: ``mavsdk_url`` is the canonical spelling (MAVSDK 4's); ``kind`` is the scheme.

    ``host``/``port`` for udp and tcp (``listen_port`` is set when the station binds a UDP port), ``device`` and
    ``baud`` for serial.
    """

    mavsdk_url: str
    listen_host: str | None = None
    listen_port: int | None = None
    kind: str = ""
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


def parse_connection(text: str) -> ConnectionUrl:
    """Translate a user-written connection string; raise LinkError saying what is wrong with it."""
    text = text.strip()
    if text.startswith(("serial", "/")):
        return _parse_serial(text)
    match = _URL.match(text)
    if match is None:
        raise LinkError(f"invalid connection {text!r}: {_EXPECTED}")
    scheme, host, port_text = match["scheme"], match["host"], match["port"]
    if not (port_text.isascii() and port_text.isdigit()) or not 0 < int(port_text) < 65536:
        raise LinkError(f"invalid connection {text!r}: port {port_text!r} is not a number from 1 to 65535")
    port = int(port_text)
    if scheme in _LISTEN_SCHEMES:
        kind = _LISTEN_SCHEMES[scheme]
        host = host or "0.0.0.0"
        if not _is_ipv4(host):
            raise LinkError(
                f"invalid connection {text!r}: a listening ({kind}) connection needs a local IP address "
                f"such as 127.0.0.1 or 0.0.0.0, not {host!r}"
            )
        listen_port = port if kind == "udpin" else None
        return ConnectionUrl(f"{kind}://{host}:{port}", host, listen_port, kind, host, port)
    if scheme in _SEND_SCHEMES:
        kind = _SEND_SCHEMES[scheme]
        if not host or host == "0.0.0.0":
            raise LinkError(f"invalid connection {text!r}: {kind} needs the vehicle's address, e.g. 127.0.0.1")
        return ConnectionUrl(f"{kind}://{host}:{port}", kind=kind, host=host, port=port)
    raise LinkError(
        f"invalid connection {text!r}: unknown scheme {scheme!r} (use udpin, udpout, udp, tcpin, tcpout or serial)"
    )


def _parse_serial(text: str) -> ConnectionUrl:
    match = _SERIAL.match(text)
    if match is None:
        raise LinkError(f"invalid connection {text!r}: expected serial:///dev/<device>:<baud>")
    baud_text = match["baud"]
    if not (baud_text.isascii() and baud_text.isdigit()) or int(baud_text) not in BAUD_RATES:
        raise LinkError(
            f"invalid connection {text!r}: baud rate {baud_text!r} is not one of {', '.join(map(str, BAUD_RATES))}"
        )
    device, baud = match["device"], int(baud_text)
    return ConnectionUrl(f"serial://{device}:{baud}", kind="serial", device=device, baud=baud)


def _is_ipv4(host: str) -> bool:
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        return False
    return True
