"""Hostile mission files, generated (seeded) from the shipped missions: every one is refused by ``check`` and by
``fly --sim`` with exit status 2 and ``file:line: field: message`` lines, no traceback, bounded time and memory,
and nothing starts or arms; a take-off from real positions that violate the separation is refused before arming."""

from __future__ import annotations

import os
import random
import re
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml
from click.testing import CliRunner

from groundstation.cli import main
from groundstation.errors import MissionErrors
from groundstation.mission.loader import MAX_FILE_BYTES, load_mission
from groundstation.sim.lockstep import run_lockstep

ROOT = Path(__file__).parents[2]
SHIPPED = sorted((ROOT / "missions").glob("*.yaml"))
SEED = 11
CPU_S_EACH = 2.0
MEMORY_EACH = 200 * 2**20

# Values that no numeric field accepts: NaN and infinities, out of every bound, booleans, wrong types, an integer
# literal of 5000 digits, a tag that would run code, an alias to nothing.
BAD_NUMBERS = [".nan", ".inf", "-.inf", "1e400", "1.0e+40", "-1.0e+40", "1" * 5000, "true", "false", "[]", "{}",
               '""', '"１２"', "!!python/object/apply:os.system ['echo armed']", "*nowhere", "0x" + "f" * 40]
# Whole-document attacks, put in front of a shipped mission.
PREFIXES = {
    "alias-bomb": "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join([f'*{chr(97 + i)}'] * 9)}]\n" for i in range(8)),
    "recursive-alias": "loop: &loop [*loop]\n",
    "deep-nesting": "deep: " + "[" * 20000 + "]" * 20000 + "\n",
    "escape-key": '"\\e[2J\\e]0;owned\\a": 1\n',
    "python-tag": "evil: !!python/object/apply:os.system ['echo armed']\n",
    "non-text-key": "? [a, b]\n: 1\n",
}
# Replacements of one line of a shipped mission (applied where the line exists).
NAMES = ['"\\e[31mred\\e[0m"', '"' + "n" * 300 + '"', '"../../etc/passwd"', '"a\\nb"', '"x\\u202e"', "''", "[]"]


@dataclass(frozen=True)
class Case:
    """One hostile file: ``text`` (or ``kind`` for a special file), and whether its errors carry a line."""

    name: str
    text: str | bytes | None = None
    kind: str = "file"  # file | fifo | device | directory
    lined: bool = True


def _numeric_leaves(data: Any, path: tuple = ()) -> Iterator[tuple]:
    if isinstance(data, dict):
        for key, value in data.items():
            yield from _numeric_leaves(value, (*path, key))
    elif isinstance(data, list):
        for index, value in enumerate(data):
            yield from _numeric_leaves(value, (*path, index))
    elif isinstance(data, int | float) and not isinstance(data, bool):
        yield path


def _with(data: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    head, *rest = path
    copy = dict(data) if isinstance(data, dict) else list(data)
    copy[head] = _with(data[head], tuple(rest), value)
    return copy


def _dump(data: Any, raw: str) -> str:
    """``data`` as YAML with the sentinel value replaced by the raw YAML text ``raw``."""
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True).replace("'@HOSTILE@'", raw)


def _cases() -> list[Case]:
    rng = random.Random(SEED)
    cases: list[Case] = []
    for path in SHIPPED:
        text = path.read_text(encoding="utf-8")
        data = yaml.safe_load(text)
        leaves = list(_numeric_leaves(data))
        for k, raw in enumerate(BAD_NUMBERS):
            for leaf in rng.sample(leaves, 2):
                cases.append(Case(f"{path.stem}-{'.'.join(map(str, leaf))}=bad{k}:{raw[:12]}",
                                  _dump(_with(data, leaf, "@HOSTILE@"), raw)))
        for name, prefix in PREFIXES.items():
            cases.append(Case(f"{path.stem}-{name}", prefix + text))
        for k, raw in enumerate(NAMES):
            cases.append(Case(f"{path.stem}-name{k}", _dump({**data, "name": "@HOSTILE@"}, raw)))
        cases.append(Case(f"{path.stem}-description-escape", _dump({**data, "description": "@HOSTILE@"},
                                                                    '"\\e[2Jcleared"')))
        first = data["fleet"][0]
        for key, raw in [("system_id", "true"), ("system_id", "1.0"), ("connection", '"udpin://127.0.0.1:１４５４０"'),
                         ("connection", '"udpin://127.0.0.1:99999"'), ("connection", '"carrier-pigeon://x:1"')]:
            fleet = [{**first, key: "@HOSTILE@"}, *data["fleet"][1:]]
            cases.append(Case(f"{path.stem}-fleet0.{key}={raw[-12:]}", _dump({**data, "fleet": fleet}, raw)))
        cases.append(Case(f"{path.stem}-duplicate-key", text + "name: again\n"))
        cases.append(Case(f"{path.stem}-two-documents", text + "---\n" + text))
        cases.append(Case(f"{path.stem}-too-big", text + "#" + "x" * MAX_FILE_BYTES + "\n", lined=False))
        cases.append(Case(f"{path.stem}-not-utf8", text.encode() + b"\n# \xff\xfe\n", lined=False))
        if not data.get("offline_only"):
            cases.extend(_geometry(path.stem, data))
    cases += [Case("empty", ""), Case("a-list", "[1, 2]\n"), Case("null", "null\n"),
              Case("fifo", kind="fifo", lined=False), Case("dev-zero", kind="device", lined=False),
              Case("a-directory", kind="directory", lined=False)]
    return cases


def _geometry(stem: str, data: dict[str, Any]) -> list[Case]:
    """Plans that cannot fly although every value is in range (missions flown with the emulator only)."""
    n = len(data["fleet"])
    first = next(i for i, s in enumerate(data["steps"]) if isinstance(s, dict) and "formation" in s)
    shape = data["steps"][first]["formation"]
    shape = shape if isinstance(shape, str) else shape["shape"]
    centre = data.get("start_center_ne_m", [0, 0])
    cramped = list(data["steps"])
    cramped[first] = {"formation": {"shape": shape, "spacing_m": 0.1}}
    turned = [*data["steps"][:-1], {"formation": {"shape": shape, "spacing_m": 0.1, "heading_deg": 180,
                                                   "transition_s": 0}}, data["steps"][-1]]
    obstacle = {"north_m": centre[0], "east_m": centre[1], "collision_radius_m": 40, "influence_radius_m": 50}
    same = {**data.get("sim", {}), "start_offsets_ne_m": [[0, 0]] * n}
    close = {**data.get("sim", {}), "start_offsets_ne_m": [[0, 0.3 * i] for i in range(n)]}
    variants = {
        "same-start": {**data, "sim": same}, "starts-0.3m-apart": {**data, "sim": close},
        "spacing-0.1": {**data, "steps": cramped}, "turn-180-at-0.1": {**data, "steps": turned},
        "obstacle-on-the-start": {**data, "obstacles": [*data.get("obstacles", []), obstacle]},
        "faster-than-px4": {**data, "limits": {**data.get("limits", {}), "max_speed_mps": 30}},
        "more-accel-than-the-vehicle": {**data, "limits": {**data.get("limits", {}), "max_accel_mps2": 15}},
        "mission-of-a-day": {**data, "steps": [*data["steps"][:-1], {"hold": 3600}, {"hold": 3600},
                                                {"hold": 3600}, data["steps"][-1]]},
    }
    return [Case(f"{stem}-{name}", yaml.safe_dump(v, sort_keys=False)) for name, v in variants.items()]


CASES = _cases()


def _materialise(case: Case, tmp: Path) -> Path:
    if case.kind == "device":
        return Path("/dev/zero")
    path = tmp / f"{len(list(tmp.iterdir())):03d}.yaml"
    if case.kind == "fifo":
        os.mkfifo(path)
    elif case.kind == "directory":
        path.mkdir()
    elif isinstance(case.text, bytes):
        path.write_bytes(case.text)
    else:
        path.write_text(case.text or "", encoding="utf-8")
    return path


def _run(args: list[str]) -> tuple[Any, float, int]:
    """The CLI in-process: (result, CPU seconds, peak traced bytes)."""
    tracemalloc.start()
    cpu = time.process_time()
    result = CliRunner().invoke(main, args)
    cpu = time.process_time() - cpu
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return result, cpu, peak


def test_at_least_200_hostile_files() -> None:
    assert len(CASES) >= 200
    assert len({c.name for c in CASES}) == len(CASES)


def test_every_hostile_file_is_refused_by_check_and_fly_with_located_errors(tmp_path: Path) -> None:
    """check and fly --sim in-process on every file: exit 2, every stderr line ``file[:line]: ...`` (with a line
    wherever the file has text), no traceback, < 2 s CPU and < 200 MB each; fly starts nothing (no flight log)."""
    failures: list[str] = []
    for case in CASES:
        path = _materialise(case, tmp_path)
        log = tmp_path / "flight.jsonl"
        for args in (["check", str(path)], ["fly", str(path), "--sim", "--log", str(log)]):
            result, cpu, peak = _run(args)
            lines = result.stderr.splitlines() if hasattr(result, "stderr") else result.output.splitlines()
            pattern = re.escape(str(path)) + (r":\d+: " if case.lined else r"(:\d+)?: ")
            problems = [
                f"exit {result.exit_code}" if result.exit_code != 2 else "",
                "traceback" if "Traceback" in result.output or not isinstance(result.exception, SystemExit) else "",
                "unlocated line" if not lines or not all(re.match(pattern, line) for line in lines) else "",
                "escape code on the terminal" if "\x1b" in result.output else "",
                f"{cpu:.2f} s CPU" if cpu > CPU_S_EACH else "",
                f"{peak / 2**20:.0f} MB" if peak > MEMORY_EACH else "",
                "a flight log was written" if log.exists() else "",
            ]
            if any(problems):
                failures.append(f"{case.name} ({args[0]}): {', '.join(p for p in problems if p)}: "
                                f"{result.output[:300]!r}")
    assert failures == []


def test_a_fifo_is_refused_at_once_without_waiting_for_a_writer(tmp_path: Path) -> None:
    fifo = tmp_path / "mission.yaml"
    os.mkfifo(fifo)
    with pytest.raises(MissionErrors) as caught:
        load_mission(fifo, flight=True)
    assert str(caught.value) == f"{fifo}: not a regular file (expected a YAML mission file)"


@pytest.mark.parametrize("name", ["same-start", "spacing-0.1", "alias-bomb", "name0"])
def test_fly_with_the_emulator_refuses_before_anything_starts(tmp_path: Path, name: str) -> None:
    """The real ``groundstation fly --sim`` process: exit 2, one located error per problem, no traceback, no
    emulator started (no 'connected', no flight log)."""
    case = next(c for c in CASES if c.name.startswith("demo-") and c.name.endswith(name))
    path = _materialise(case, tmp_path)
    log = tmp_path / "flight.jsonl"
    done = subprocess.run([sys.executable, "-m", "groundstation", "fly", str(path), "--sim", "--log", str(log)],
                          capture_output=True, text=True, timeout=60, check=False,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f"{path}:") and "Traceback" not in done.stderr, done.stderr
    assert "connected" not in done.stderr and not log.exists()


def test_the_station_refuses_to_take_off_from_real_positions_too_close_and_nothing_arms() -> None:
    """A mission that checks (its own layout is fine) flown from vehicles standing 0.5 m apart: the take-off is
    refused before any vehicle arms (the emulator's truth), with the pair named."""
    mission = load_mission(ROOT / "missions" / "demo.yaml", flight=True)
    result = run_lockstep(mission, seed=3, layout_ne_m=[(0, 0), (0, 5), (-5, 0), (-5, 0.5)], response="fast")
    assert not result.ok
    assert "vehicles 3 and 4 start 0.50 m apart" in result.mission.reason
    assert result.final_truth and not any(t.armed for t in result.final_truth)
    assert all(t.setpoints_received == 0 for t in result.final_truth)
