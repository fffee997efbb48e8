"""Import rules that keep the design honest: a pure core, one package touching MAVSDK, an independent emulator."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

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


def test_the_import_contracts_hold() -> None:
    """The layers and confinements of pyproject.toml's ``[tool.importlinter]`` (MAVSDK only in ``link/``, Textual
    only in ``tui/``, a core without I/O libraries, an emulator independent of the station): import-linter, on
    the real import graph (indirect imports included where the contract says so)."""
    from importlinter.cli import lint_imports

    assert lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True) == 0


# The lockstep simulator is the station closed around the emulator's plant (SwarmEngine), in one process and in
# virtual time, as `fly --sim` already is with the emulator as a subprocess: that one module may import sim_stub.
LOCKSTEP = ROOT / "groundstation" / "sim" / "lockstep.py"


def test_only_the_lockstep_simulator_imports_the_emulator() -> None:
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
