"""Load a mission file: YAML with line numbers -> pydantic validation -> semantic checks -> ``Mission``.

Every problem becomes a ``MissionError`` naming the file, the line, the field (``steps[3].goto.speed_mps``) and
what was expected; all of them are raised together as one ``MissionErrors``. Nothing here raises a traceback
for a bad file.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import ValidationError
from pydantic_core import ErrorDetails

from groundstation.errors import MissionError, MissionErrors
from groundstation.mission.check import Issue, check_mission
from groundstation.mission.convert import flight_plan, sim_start_ne_m
from groundstation.mission.plan import takeoff_layer_m, takeoff_layers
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
    "string_pattern_mismatch": "letters, digits, spaces, '.', '_' or '-', starting with a letter or digit (it names the log file)",
}
_BOUNDS = {"gt": "> {}", "ge": ">= {}", "lt": "< {}", "le": "<= {}"}

MAX_FILE_BYTES = 256 * 1024
"""Largest mission file read (the shipped ones are under 8 KiB)."""
MAX_NESTING = 16
"""Deepest nesting of YAML mappings and lists (a mission needs 5)."""
MAX_INT_DIGITS = 12
"""Longest integer literal, digits (a port or a system id needs 5)."""


def load_mission(path: str | Path, *, flight: bool = False) -> Mission:
    """Read, validate and check a mission file; raise ``MissionErrors`` listing every problem found.
    ``flight``: the mission is to be flown (``fly``, ``tui``, ``simulate --vehicles``): an ``offline_only`` one is
    refused."""
    file = str(path)
    return parse_mission(read_mission_text(path), file=file, flight=flight)


def read_mission_text(path: str | Path) -> str:
    """The text of a mission file: a regular file of at most ``MAX_FILE_BYTES``, UTF-8 (a FIFO, a device or a
    directory is refused at once, without reading or waiting)."""
    file = str(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        raise MissionErrors([MissionError(f"cannot read the file: {exc.strerror}", file=file)]) from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise MissionErrors([MissionError("not a regular file", file=file, expected="a YAML mission file")])
        if info.st_size > MAX_FILE_BYTES:
            raise MissionErrors([MissionError(f"the file has {info.st_size} bytes", file=file,
                                              expected=f"at most {MAX_FILE_BYTES} bytes")])
        data = os.read(fd, MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise MissionErrors([MissionError(f"cannot read the file: {exc.strerror}", file=file)]) from None
    finally:
        os.close(fd)
    if len(data) > MAX_FILE_BYTES:
        raise MissionErrors([MissionError("the file grew beyond the size limit while read", file=file,
                                          expected=f"at most {MAX_FILE_BYTES} bytes")])
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MissionErrors([MissionError(f"not UTF-8 text (byte {exc.start})", file=file,
                                          expected="a UTF-8 YAML file")]) from None


def parse_mission(text: str, *, file: str = "<mission>", flight: bool = False) -> Mission:
    """Validate and check mission YAML ``text``; ``file`` names it in errors; ``flight`` as in ``load_mission``."""
    data, lines = _parse_yaml(text, file)
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionErrors([_from_pydantic(err, lines, file) for err in exc.errors()]) from None
    issues = check_mission(mission)
    if issues:
        raise MissionErrors([_from_issue(issue, lines, file) for issue in issues])
    if flight and mission.offline_only:
        raise MissionErrors([_from_issue(Issue(("offline_only",), "the mission is for the offline simulation only",
                                               "a mission without offline_only: true (simulate flies this one)"),
                                         lines, file)])
    return mission


def format_field(loc: Loc) -> str:
    """``("steps", 3, "goto", "speed_mps")`` -> ``"steps[3].goto.speed_mps"`` (a key that is not plain printable
    text is shown quoted, so no escape code from a file reaches the terminal)."""
    text = ""
    for part in loc:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            name = str(part) if str(part).isprintable() and str(part).isascii() else ascii(str(part))
            text += f".{name}" if text else name
    return text


def _parse_yaml(text: str, file: str) -> tuple[Any, dict[Loc, int]]:
    """The document's data and the 1-based line of every key / list item, by location. Aliases are refused
    (no alias bomb), nesting and integer literals are bounded, keys are plain text."""
    loader = yaml.CSafeLoader(text)
    try:
        _refuse_aliases_and_depth(text, file)
        root = loader.get_single_node()
        if root is None:
            raise MissionErrors([MissionError("a mission is a mapping of keys", file=file, line=1,
                                              expected="name:, fleet:, steps: ...")])
        lines: dict[Loc, int] = {(): root.start_mark.line + 1}
        errors = [MissionError(message, file=file, line=line, field=format_field(loc) or None, expected=expected)
                  for loc, message, line, expected in _walk(root, (), lines)]
        if errors:
            raise MissionErrors(errors)
        data = loader.construct_document(root)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        line = mark.line + 1 if mark is not None else None
        raise MissionErrors([MissionError(f"not valid YAML: {problem}", file=file, line=line)]) from None
    finally:
        loader.dispose()
    if not isinstance(data, dict):
        raise MissionErrors([MissionError("a mission is a mapping of keys", file=file, line=lines[()],
                                          expected="name:, fleet:, steps: ...")])
    return data, lines


def _refuse_aliases_and_depth(text: str, file: str) -> None:
    """Scan the YAML events (before anything is built): refuse any alias and nesting beyond ``MAX_NESTING``."""
    depth = 0
    for event in yaml.parse(text, Loader=yaml.CSafeLoader):
        if isinstance(event, yaml.AliasEvent):
            raise MissionErrors([MissionError("YAML aliases (*name) are not allowed in a mission", file=file,
                                              line=event.start_mark.line + 1, expected="each value written out")])
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_NESTING:
                raise MissionErrors([MissionError("nested too deep", file=file, line=event.start_mark.line + 1,
                                                  expected=f"at most {MAX_NESTING} levels of lists and mappings")])
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1


def _walk(node: yaml.Node, loc: Loc, lines: dict[Loc, int]) -> Iterator[tuple[Loc, str, int, str | None]]:
    """Record lines below ``node`` into ``lines``; yield (location, message, line, expected) of each duplicate or
    non-text key and each over-long integer literal."""
    if isinstance(node, yaml.MappingNode):
        seen: set[str] = set()
        for key_node, value_node in node.value:
            line = key_node.start_mark.line + 1
            if not isinstance(key_node, yaml.ScalarNode):
                yield loc, "a key is a list or a mapping", line, "plain text keys"
                continue
            key = key_node.value
            child = (*loc, key)
            if key in seen:
                yield child, f"duplicate key {key!a}", line, None
            seen.add(key)
            lines[child] = line
            yield from _walk(value_node, child, lines)
    elif isinstance(node, yaml.SequenceNode):
        for index, item in enumerate(node.value):
            lines[(*loc, index)] = item.start_mark.line + 1
            yield from _walk(item, (*loc, index), lines)
    elif node.tag.endswith(":int") and len(node.value) > MAX_INT_DIGITS:
        yield loc, f"integer literal of {len(node.value)} characters", node.start_mark.line + 1, \
            f"at most {MAX_INT_DIGITS} digits"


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
    if err["type"] == "string_too_long":
        return f"has {len(err['input'])} characters"
    if err["type"] in _EXPECTED_BY_TYPE or err["type"] in ("literal_error", "enum") or set(err.get("ctx") or {}) & set(_BOUNDS):
        return f"invalid value {_shown(err['input'])}"
    return err["msg"].removeprefix("Value error, ")


def _shown(value: Any, limit: int = 60) -> str:
    """``repr`` of a value from the file, cut to ``limit`` characters (escapes every control character)."""
    text = ascii(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _expected(kind: str, ctx: dict[str, Any]) -> str | None:
    if "expected" in ctx:
        return str(ctx["expected"])
    bounds = [fmt.format(f"{ctx[key]:g}") for key, fmt in _BOUNDS.items() if key in ctx]
    if bounds:
        return "a number " + " and ".join(bounds)
    if kind == "too_short":
        return f"at least {ctx.get('min_length')} item(s)"
    if kind == "too_long":
        return f"at most {ctx.get('max_length')} item(s)"
    if kind == "string_too_long":
        return f"at most {ctx.get('max_length')} characters"
    return _EXPECTED_BY_TYPE.get(kind)


def _from_issue(issue: Issue, lines: dict[Loc, int], file: str) -> MissionError:
    return MissionError(issue.message, file=file, line=_line(issue.loc, lines), field=format_field(issue.loc),
                        expected=issue.expected)


def summary_line(mission: Mission) -> str:
    """One line describing a valid mission, for ``groundstation check``."""
    leaders = len(mission.leader_indices)
    kinds = ", ".join(step.kind for step in mission.steps)
    offline = "; offline only: simulate flies it, fly refuses it" if mission.offline_only else _layers_note(mission)
    return (f"'{mission.name}': {len(mission.fleet)} vehicles ({leaders} leaders), {len(mission.obstacles)} "
            f"obstacle(s), {len(mission.steps)} steps ({kinds}){offline}")


def _layers_note(mission: Mission) -> str:
    """What take-off layers the emulator's layout needs (``mission.plan.takeoff_layers``), if any."""
    limits = flight_plan(mission).limits
    layers = takeoff_layers(sim_start_ne_m(mission), limits)
    if not layers.any():
        return ""
    ids = [v.system_id for v in mission.fleet]
    up = ", ".join(f"vehicle{'s' if (layers == k).sum() > 1 else ''} "
                   f"{' and '.join(str(ids[i]) for i in np.flatnonzero(layers == k))} +{k * takeoff_layer_m(limits):g} m"
                   for k in range(1, layers.max() + 1))  # fmt: skip
    return f"; from the emulator's layout, vehicles too close for one altitude take off higher, first ({up})"
