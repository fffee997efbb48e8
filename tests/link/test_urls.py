"""Connection strings users write (MAVSDK 4, legacy MAVSDK, pymavlink) and the clear errors for bad ones."""

from __future__ import annotations

import socket

import pytest

from groundstation.errors import LinkError
from groundstation.link.urls import check_port_free, parse_connection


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
        ("14540", "expected udpin://"),
    ],
)
def test_invalid_forms_are_refused_with_a_reason(written: str, complaint: str) -> None:
    with pytest.raises(LinkError, match="invalid connection") as info:
        parse_connection(written)
    assert complaint in str(info.value)


def test_a_taken_udpin_port_is_refused_naming_it() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as MAVSDK binds
        squatter.bind(("127.0.0.1", 0))
        port = squatter.getsockname()[1]
        with pytest.raises(LinkError, match=f"UDP port {port} .* already in use"):
            check_port_free(parse_connection(f"udpin://127.0.0.1:{port}"))
        with pytest.raises(LinkError, match=f"UDP port {port}"):
            check_port_free(parse_connection(f"udpin://0.0.0.0:{port}"))
    check_port_free(parse_connection(f"udpin://127.0.0.1:{port}"))  # free again once closed
