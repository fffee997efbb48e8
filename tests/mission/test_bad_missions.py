"""One broken mission file per failure mode (tests/mission/bad/): the error names the file, the line marked
``# <-- here``, the field (from the ``expect-field:`` header) and what was expected (``expect-says:``)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from groundstation.errors import MissionErrors
from groundstation.mission.loader import load_mission

BAD = sorted((Path(__file__).parent / "bad").glob("*.yaml"))


def _expectation(path: Path) -> tuple[str | None, str, int]:
    text = path.read_text(encoding="utf-8")
    field = re.search(r"expect-field: (\S+)", text)[1]
    says = re.search(r"expect-says: (.+)", text)[1].strip()
    line = next(i for i, row in enumerate(text.splitlines(), start=1) if "# <-- here" in row)
    return (None if field == "-" else field), says, line


def test_there_is_a_file_per_failure_mode() -> None:
    assert len(BAD) >= 30


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_mission_is_refused_with_file_line_field_and_expectation(path: Path) -> None:
    field, says, line = _expectation(path)
    with pytest.raises(MissionErrors) as caught:
        load_mission(path)
    matching = [e for e in caught.value.errors if e.field == field]
    assert matching, f"no error for field {field!r}; got: {caught.value}"
    error = matching[0]
    assert error.file == str(path)
    assert error.line == line, str(error)
    assert says in f"{error.message} (expected {error.expected})", str(error)
    assert str(error).startswith(f"{path}:{line}: ")


def test_a_missing_file_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(MissionErrors) as caught:
        load_mission(tmp_path / "nope.yaml")
    assert [e.message.startswith("cannot read the file") for e in caught.value.errors] == [True]
    assert "nope.yaml" in str(caught.value)


def test_every_problem_of_a_file_is_reported_at_once(tmp_path: Path) -> None:
    text = (Path(__file__).parent / "bad" / "negative_speed.yaml").read_text(encoding="utf-8")
    path = tmp_path / "two.yaml"
    path.write_text(text.replace("name: bad-example", "name: bad-example\nrate_hz: 2"), encoding="utf-8")
    with pytest.raises(MissionErrors) as caught:
        load_mission(path)
    assert {e.field for e in caught.value.errors} == {"rate_hz", "steps[2].goto.speed_mps"}
