"""The mission's MAVLink signing key: from a key file or the mission, checked at load, never shown."""

from __future__ import annotations

from pathlib import Path

import pytest

from groundstation.errors import GroundStationError
from groundstation.mission.loader import load_mission

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
KEY_HEX = "3c" * 32


def with_signing(tmp_path: Path, signing_yaml: str) -> Path:
    text = (MISSIONS / "demo.yaml").read_text(encoding="utf-8")
    path = tmp_path / "signed.yaml"
    path.write_text(text.replace("sim:\n", f"signing: {signing_yaml}\nsim:\n", 1), encoding="utf-8")
    return path


def test_a_key_file_or_a_mission_key_gives_the_key_and_neither_is_shown(tmp_path: Path) -> None:
    key_file = tmp_path / "fleet.key"
    key_file.write_text(KEY_HEX + "\n", encoding="ascii")
    from_file = load_mission(with_signing(tmp_path, f"{{key_file: {key_file}}}"))
    inline = load_mission(with_signing(tmp_path, f"{{key: '{KEY_HEX}'}}"))
    for mission in (from_file, inline):
        assert mission.signing is not None and mission.signing.key_bytes() == bytes.fromhex(KEY_HEX)
        assert KEY_HEX not in repr(mission) and KEY_HEX not in mission.model_dump_json()


@pytest.mark.parametrize(
    ("signing_yaml", "complaint"),
    [
        (f"{{key: '{KEY_HEX[:-1]}'}}", "expected 64 hexadecimal digits"),
        (f"{{key: '{KEY_HEX}', key_file: /nonexistent}}", "exactly one of key and key_file"),
        ("{key_file: /nonexistent/fleet.key}", "cannot read key_file /nonexistent/fleet.key"),
    ],
)
def test_a_bad_key_is_refused_without_echoing_it(tmp_path: Path, signing_yaml: str, complaint: str) -> None:
    with pytest.raises(GroundStationError) as refused:
        load_mission(with_signing(tmp_path, signing_yaml))
    assert complaint in str(refused.value) and "signing" in str(refused.value)
    assert KEY_HEX[:-1] not in str(refused.value)
