"""Load a mission file: YAML with line numbers -> pydantic validation -> semantic checks -> ``Mission``.

Every problem becomes a ``MissionError`` naming the file, the line, the field (``steps[3].goto.speed_mps``) and
what was expected; all of them are raised together as one ``MissionErrors``. Nothing here raises a traceback
for a bad file.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError
from pydantic_core import ErrorDetails

from groundstation.errors import MissionError, MissionErrors
from groundstation.mission.check import Issue, check_mission
from groundstation.mission.schema import Mission

Loc = tuple[str | int, ...]

_EXPECTED_BY_TYPE = {
    "missing": "a value",
    "float_parsing": "a number",
    "float_type": "a number",
    "int_parsing": "a whole number",
    "int_type": "a whole number",
    "int_from_float": "a whole number",
    "bool_parsing": "true or false",
    "bool_type": "true or false",
    "string_type": "text",
    "list_type": "a list",
    "tuple_type": "a list",
    "dict_type": "a mapping",
    "model_type": "a mapping",
    "model_attributes_type": "a mapping",
    "finite_number": "a finite number",
}
_BOUNDS = {"gt": "> {}", "ge": ">= {}", "lt": "< {}", "le": "<= {}"}


def load_mission(path: str | Path) -> Mission:
    """Read, validate and check a mission file; raise ``MissionErrors`` listing every problem found."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionErrors([MissionError(f"cannot read the file: {exc}", file=file)]) from exc
    return parse_mission(text, file=file)


def parse_mission(text: str, *, file: str = "<mission>") -> Mission:
    """Validate and check mission YAML ``text``; ``file`` names it in errors."""
    data, lines = _parse_yaml(text, file)
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionErrors([_from_pydantic(err, lines, file) for err in exc.errors()]) from None
    issues = check_mission(mission)
    if issues:
        raise MissionErrors([_from_issue(issue, lines, file) for issue in issues])
    return mission


def format_field(loc: Loc) -> str:
    """``("steps", 3, "goto", "speed_mps")`` -> ``"steps[3].goto.speed_mps"``."""
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _parse_yaml(text: str, file: str) -> tuple[Any, dict[Loc, int]]:
    """The document's data and the 1-based line of every key / list item, by location."""
    try:
        root = yaml.compose(text, Loader=yaml.CSafeLoader)
        data = yaml.load(text, Loader=yaml.CSafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        line = mark.line + 1 if mark is not None else None
        raise MissionErrors([MissionError(f"not valid YAML: {problem}", file=file, line=line)]) from None
    if not isinstance(data, dict) or root is None:
        line = root.start_mark.line + 1 if root is not None else 1
        raise MissionErrors([MissionError("a mission is a mapping of keys", file=file, line=line,
                                          expected="name:, fleet:, steps: ...")])
    lines: dict[Loc, int] = {(): root.start_mark.line + 1}
    errors = [MissionError(f"duplicate key {key!r}", file=file, line=line, field=format_field(loc))
              for loc, key, line in _walk(root, (), lines)]
    if errors:
        raise MissionErrors(errors)
    return data, lines


def _walk(node: yaml.Node, loc: Loc, lines: dict[Loc, int]) -> Iterator[tuple[Loc, str, int]]:
    """Record lines below ``node`` into ``lines``; yield (location, key, line) of each duplicate key."""
    if isinstance(node, yaml.MappingNode):
        seen: set[str] = set()
        for key_node, value_node in node.value:
            key = key_node.value
            child = (*loc, key)
            if key in seen:
                yield child, key, key_node.start_mark.line + 1
            seen.add(key)
            lines[child] = key_node.start_mark.line + 1
            yield from _walk(value_node, child, lines)
    elif isinstance(node, yaml.SequenceNode):
        for index, item in enumerate(node.value):
            lines[(*loc, index)] = item.start_mark.line + 1
            yield from _walk(item, (*loc, index), lines)


def _line(loc: Loc, lines: dict[Loc, int]) -> int | None:
    """Line of the longest prefix of ``loc`` present in the file."""
    for end in range(len(loc), -1, -1):
        if loc[:end] in lines:
            return lines[loc[:end]]
    return None


def _from_pydantic(err: ErrorDetails, lines: dict[Loc, int], file: str) -> MissionError:
    ctx = err.get("ctx") or {}
    loc: Loc = tuple(err["loc"])
    if err["type"] == "unknown_key":
        loc = (*loc, ctx["key"])
    message = _message(err)
    return MissionError(message, file=file, line=_line(loc, lines), field=format_field(loc) or None,
                        expected=_expected(err["type"], ctx))


def _message(err: ErrorDetails) -> str:
    """pydantic's message, or a shorter one naming the value when ``expected`` says the rest."""
    if err["type"] == "missing":
        return "required key is missing"
    if err["type"] == "too_short":
        return f"has {err['ctx'].get('actual_length')} item(s)"
    if err["type"] in _EXPECTED_BY_TYPE or err["type"] in ("literal_error", "enum") or set(err.get("ctx") or {}) & set(_BOUNDS):
        return f"invalid value {err['input']!r}"
    return err["msg"].removeprefix("Value error, ")


def _expected(kind: str, ctx: dict[str, Any]) -> str | None:
    if "expected" in ctx:
        return str(ctx["expected"])
    bounds = [fmt.format(f"{ctx[key]:g}") for key, fmt in _BOUNDS.items() if key in ctx]
    if bounds:
        return "a number " + " and ".join(bounds)
    if kind == "too_short":
        return f"at least {ctx.get('min_length')} item(s)"
    return _EXPECTED_BY_TYPE.get(kind)


def _from_issue(issue: Issue, lines: dict[Loc, int], file: str) -> MissionError:
    return MissionError(issue.message, file=file, line=_line(issue.loc, lines), field=format_field(issue.loc),
                        expected=issue.expected)


def summary_line(mission: Mission) -> str:
    """One line describing a valid mission, for ``groundstation check``."""
    leaders = len(mission.leader_indices)
    kinds = ", ".join(step.kind for step in mission.steps)
    return (f"'{mission.name}': {len(mission.fleet)} vehicles ({leaders} leaders), {len(mission.obstacles)} "
            f"obstacle(s), {len(mission.steps)} steps ({kinds})")
