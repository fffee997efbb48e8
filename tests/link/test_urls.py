"""Connection strings users write (MAVSDK 4, legacy MAVSDK, pymavlink) and the clear errors for bad ones."""

from __future__ import annotations

import pytest

from groundstation.errors import LinkError
from groundstation.link.urls import parse_connection


@pytest.mark.parametrize(
    ("written", "mavsdk_url", "port"),
    [
        ("udpin://127.0.0.1:14540", "udpin://127.0.0.1:14540", 14540),
        ("udpin:127.0.0.1:14541", "udpin://127.0.0.1:14541", 14541),  # pymavlink / MAVProxy
        ("udpin://:14542", "udpin://0.0.0.0:14542", 14542),
        ("udp://:14543", "udpin://0.0.0.0:14543", 14543),  # MAVSDK 1-3 listen form
        ("udp://0.0.0.0:14544", "udpin://0.0.0.0:14544", 14544),
        ("udpout://localhost:14580", "udpout://localhost:14580", None),
        ("udpout:10.0.0.2:14581", "udpout://10.0.0.2:14581", None),
        ("serial:///dev/ttyUSB0:57600", "serial:///dev/ttyUSB0:57600", None),
        ("/dev/ttyACM0,115200", "serial:///dev/ttyACM0:115200", None),  # pymavlink
        ("tcpin://0.0.0.0:5760", "tcpin://0.0.0.0:5760", None),
        ("tcpout://localhost:5760", "tcpout://localhost:5760", None),
    ],
)
def test_accepted_forms_become_mavsdk4_urls(written: str, mavsdk_url: str, port: int | None) -> None:
    url = parse_connection(written)
    assert url.mavsdk_url == mavsdk_url
    assert url.listen_port == port


@pytest.mark.parametrize(
    ("written", "complaint"),
    [
        ("udpin://localhost:14540", "local IP address"),
        ("udpin://127.0.0.1:99999", "1 to 65535"),
        ("udpin://127.0.0.1:abc", "1 to 65535"),
        ("udpout://0.0.0.0:14540", "vehicle's address"),
        ("udp://127.0.0.1:14540?x=1", "expected udpin://"),
        ("tcp://127.0.0.1:5760", "unknown scheme 'tcp'"),
        ("udpin://127.0.0.1:\uff11\uff14\uff15\uff14\uff10", "1 to 65535"),  # full-width digits
        ("tcpin://localhost:5760", "local IP address"),
        ("serial:///dev/ttyUSB0:12345", "baud rate"),
        ("serial://ttyUSB0", "serial:///dev/"),
        ("14540", "expected udpin://"),
    ],
)
def test_invalid_forms_are_refused_with_a_reason(written: str, complaint: str) -> None:
    with pytest.raises(LinkError, match="invalid connection") as info:
        parse_connection(written)
    assert complaint in str(info.value)
