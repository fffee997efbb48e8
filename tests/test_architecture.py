"""Import rules that keep the design honest: a pure core, one package touching MAVSDK, an independent emulator."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    """Top-level module names imported by one source file (absolute imports only)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def _sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _offenders(files: list[Path], forbidden: tuple[str, ...]) -> list[str]:
    return [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in files
        for name in sorted(_imports(path))
        if any(name == f or name.startswith(f + ".") for f in forbidden)
    ]


def test_core_is_pure() -> None:
    forbidden = ("mavsdk", "textual", "yaml", "asyncio", "pymavlink", "sim_stub", "logging", "time", "click")
    files = _sources("groundstation/core")
    assert files, "groundstation/core has no sources"
    assert _offenders(files, forbidden) == []


def test_core_does_not_import_the_outer_layers() -> None:
    outer = tuple(
        f"groundstation.{m}" for m in ("link", "mission", "loop", "station", "tui", "cli", "flightlog", "sim")
    )
    assert _offenders(_sources("groundstation/core"), outer) == []


@pytest.mark.parametrize("package", ["groundstation/core", "groundstation/mission", "sim_stub"])
def test_only_link_imports_mavsdk(package: str) -> None:
    assert _offenders(_sources(package), ("mavsdk",)) == []


def test_mavsdk_is_confined_to_the_link_package() -> None:
    files = [p for p in _sources("groundstation") if "link" not in p.relative_to(ROOT / "groundstation").parts]
    assert _offenders(files, ("mavsdk",)) == []


def test_textual_is_confined_to_the_tui_package() -> None:
    files = [p for p in _sources("groundstation") if p.relative_to(ROOT / "groundstation").parts[0] != "tui"]
    assert _offenders(files, ("textual",)) == []


# The lockstep simulator is the station closed around the emulator's plant (SwarmEngine), in one process and in
# virtual time, as `fly --sim` already is with the emulator as a subprocess: that one module may import sim_stub.
LOCKSTEP = ROOT / "groundstation" / "sim" / "lockstep.py"


def test_emulator_and_station_do_not_import_each_other() -> None:
    assert _offenders(_sources("sim_stub"), ("groundstation",)) == []
    assert _offenders([p for p in _sources("groundstation") if p != LOCKSTEP], ("sim_stub",)) == []


def test_the_lockstep_exception_is_one_existing_module() -> None:
    assert LOCKSTEP.is_file() and _offenders([LOCKSTEP], ("sim_stub",)) != []


def test_checking_a_mission_does_not_load_mavsdk() -> None:
    """``groundstation check`` (schema, loader, URL parsing) starts without paying for mavsdk's import."""
    code = (
        "import sys, groundstation.cli, groundstation.mission.loader, groundstation.link.urls, groundstation.link;"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'mavsdk'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"
