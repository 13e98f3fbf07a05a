"""One validation layer for every file mpc4wis reads: robots, ``[can]``, scenarios, commands.

Each file is read once (:func:`read_toml`: cannot be read, not UTF-8 and not valid TOML
are errors that say so), then checked against a pydantic model of its layout
(:func:`validate`): unknown keys and tables are errors, numbers must be numbers (not
booleans or strings) and finite, and every error names the file, the key path (e.g.
``goals[1].y_m``) and its line. The checks that need more than one value (limits in
order, a goal in free space) belong to the objects the files describe; they raise
through :meth:`Document.error` so that they name the key and the line too.

This module knows the layouts only; it imports nothing of the rest of the package but
its errors, so every layer can use it.
"""

from __future__ import annotations

import collections.abc
import difflib
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, ClassVar, Literal, TypeVar, Union, get_args, get_origin

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    ValidationError,
    create_model,
)

from mpc4wis.errors import ConfigurationError

__all__ = [
    "MAX_TIME_LIMIT_S",
    "CanTable",
    "CommandsFile",
    "Document",
    "FileModel",
    "GoalsFile",
    "MapFile",
    "RobotFile",
    "RosMapFile",
    "ScenarioFile",
    "model_for",
    "parse_toml",
    "read_toml",
    "strict_type",
    "validate",
]

#: A number in a file: an int or a float, never a boolean or a string, and finite.
Number = StrictFloat
#: The longest simulated run [s]: an hour (a planner that never arrives runs this long).
MAX_TIME_LIMIT_S = 3600.0
#: Loc of a value in a file: table names, array indices and the key.
Loc = tuple[str | int, ...]


def _as_list(value: Any) -> Any:
    """Return a scalar as a list of one (it stands for the same value for every wheel)."""
    return value if isinstance(value, list | tuple) else [value]


def _none_word(value: Any) -> Any:
    """Return None for ``"none"`` or ``"free"`` (an unset value in a file), else ``value``."""
    if isinstance(value, str) and value.strip().lower() in ("none", "free"):
        return None
    return value


PerWheelInt = Annotated[list[StrictInt], BeforeValidator(_as_list)]
PerWheelNumber = Annotated[list[Number], BeforeValidator(_as_list)]
NumberOrNone = Annotated[Number | None, BeforeValidator(_none_word)]


class FileModel(BaseModel):
    """The layout of one table: unknown keys refused, numbers finite, frozen.

    Subclasses may give ``hints``: per field, what to write when it is missing.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)
    hints: ClassVar[dict[str, str]] = {}


# ---------------------------------------------------------------------------------------
# The layouts
# ---------------------------------------------------------------------------------------
class RobotTable(FileModel):
    """``[robot]`` of a robot file (unset keys take :class:`mpc4wis.model.Robot`'s defaults)."""

    name: StrictStr | None = None
    wheel_radius_m: Number | None = None
    max_wheel_speed_rad_s: Number | None = None
    max_steer_rate_rad_s: Number | None = None
    max_body_velocity: tuple[Number, Number, Number] | None = None
    max_body_accel: tuple[Number, Number, Number] | None = None
    allow_narrow_range: StrictBool | None = None
    footprint_margin_m: Number | None = None


class WheelTable(FileModel):
    """One ``[[wheels]]`` table: a steering axis and its limits."""

    name: StrictStr | None = None
    x_m: Number
    y_m: Number
    steer_min_deg: Number
    steer_max_deg: Number


class CanTable(FileModel):
    """``[can]``: node ids, directions, gear ratios per wheel, rates and timeouts.

    A per-wheel key takes one value per wheel or one value for all wheels.
    """

    steer_node_ids: PerWheelInt | None = None
    drive_node_ids: PerWheelInt | None = None
    steer_direction: PerWheelInt | None = None
    drive_direction: PerWheelInt | None = None
    steer_gear_ratio: PerWheelNumber | None = None
    drive_gear_ratio: PerWheelNumber | None = None
    steer_offset_deg: PerWheelNumber | None = None
    control_rate_hz: Number | None = None
    encoder_period_s: Number | None = None
    heartbeat_period_s: Number | None = None
    feedback_timeout_s: Number | None = None
    heartbeat_timeout_s: Number | None = None
    drive_watchdog_s: Number | None = None
    arm_timeout_s: Number | None = None
    stop_timeout_s: Number | None = None
    stop_decel_m_s2: Number | None = None
    max_error_frames: StrictInt | None = None
    error_window_s: Number | None = None
    max_send_failures: StrictInt | None = None
    max_feedback_latency_s: Number | None = None
    latency_probe_period_s: Number | None = None
    disarm_confirm_s: Number | None = None
    endpoints_file: str | None = None
    #: The keys that take one value per wheel.
    per_wheel_keys: ClassVar[tuple[str, ...]] = (
        "steer_node_ids",
        "drive_node_ids",
        "steer_direction",
        "drive_direction",
        "steer_gear_ratio",
        "drive_gear_ratio",
        "steer_offset_deg",
    )


class RobotFile(FileModel):
    """A robot file: ``[robot]``, two or more ``[[wheels]]``, an optional ``[can]``."""

    robot: RobotTable = Field(default_factory=RobotTable)
    wheels: list[WheelTable] = Field(min_length=2)
    can: CanTable | None = None
    hints: ClassVar[dict[str, str]] = {
        "wheels": "a robot needs at least 2 [[wheels]] tables with x_m, y_m, steer_min_deg "
        "and steer_max_deg"
    }


Box = tuple[Number, Number, Number, Number]
Disc = tuple[Number, Number, Number]


class MapTable(FileModel):
    """``[map]`` of a scenario: a bounded map or an ASCII one, with obstacles."""

    resolution_m: Number = Field(0.05, gt=0.0, le=0.5)
    bounds_m: Box | None = None
    border_m: Number | None = Field(None, ge=0.0)
    rows: list[StrictStr] | None = None
    origin_m: tuple[Number, Number] | None = None
    robot_radius_m: Number = Field(0.3, ge=0.0)
    inflation_radius_m: Number = Field(0.55, gt=0.0)
    rectangles: list[Box] = Field(default_factory=list)
    circles: list[Disc] = Field(default_factory=list)
    walls: list[Box] = Field(default_factory=list)
    wall_thickness_m: Number = Field(0.2, gt=0.0)


class StartTable(FileModel):
    """``[start]``: the start pose."""

    x_m: Number
    y_m: Number
    yaw_deg: Number = 0.0


class GoalDefaults(FileModel):
    """``[goal_defaults]``: tolerances of goals that give none."""

    xy_tolerance_m: Number = Field(0.25, gt=0.0)
    yaw_tolerance_deg: Number = Field(20.0, gt=0.0)


class GoalTable(FileModel):
    """One ``[[goals]]`` table."""

    x_m: Number
    y_m: Number
    yaw_deg: NumberOrNone = None
    xy_tolerance_m: Number | None = Field(None, gt=0.0)
    yaw_tolerance_deg: Number | None = Field(None, gt=0.0)
    stop: StrictBool = False
    hints: ClassVar[dict[str, str]] = {"yaw_deg": 'a number, or "none" for a free heading'}


class ScenarioFile(FileModel):
    """A scenario file: a map, a start pose and the goals."""

    name: StrictStr | None = Field(None, min_length=1)
    description: StrictStr = ""
    time_limit_s: Number = Field(gt=0.0, le=MAX_TIME_LIMIT_S)
    nominal_travel_time_s: Number | None = Field(None, gt=0.0)
    jitter_m: Number = Field(0.08, ge=0.0)
    map: MapTable
    start: StartTable
    goal_defaults: GoalDefaults = GoalDefaults()
    goals: list[GoalTable] = Field(min_length=1)
    hints: ClassVar[dict[str, str]] = {
        "goals": "add at least one [[goals]] table with x_m and y_m",
        "map": "add a [map] table (resolution_m and bounds_m, or rows)",
        "start": "add a [start] table with x_m, y_m (and yaw_deg)",
        "time_limit_s": "add `time_limit_s = <seconds>`",
    }


class MapFile(FileModel):
    """A scenario file read for its map: only ``[map]`` is required.

    The other keys of a scenario may be present (a whole scenario file serves as a map);
    they are checked like a scenario's.
    """

    name: StrictStr | None = Field(None, min_length=1)
    description: StrictStr = ""
    time_limit_s: Number | None = Field(None, gt=0.0, le=MAX_TIME_LIMIT_S)
    nominal_travel_time_s: Number | None = Field(None, gt=0.0)
    jitter_m: Number = Field(0.08, ge=0.0)
    map: MapTable
    start: StartTable | None = None
    goal_defaults: GoalDefaults = GoalDefaults()
    goals: list[GoalTable] = Field(default_factory=list)
    hints: ClassVar[dict[str, str]] = {"map": ScenarioFile.hints["map"]}


class GoalsFile(FileModel):
    """A goals file: an optional ``[start]``, ``[goal_defaults]`` and the ``[[goals]]``."""

    start: StartTable | None = None
    goal_defaults: GoalDefaults = GoalDefaults()
    goals: list[GoalTable] = Field(min_length=1)
    hints: ClassVar[dict[str, str]] = {"goals": ScenarioFile.hints["goals"]}


class RosMapFile(FileModel):
    """A ROS ``map_server`` map YAML (``image`` relative to the YAML file)."""

    image: StrictStr = Field(min_length=1)
    resolution: Number = Field(gt=0.0)
    origin: tuple[Number, Number, Number]
    negate: Literal[0, 1] = 0
    occupied_thresh: Number = Field(ge=0.0, le=1.0)
    free_thresh: Number = Field(ge=0.0, le=1.0)
    mode: Literal["trinary", "scale", "raw"] = "trinary"
    hints: ClassVar[dict[str, str]] = {
        "image": "add `image: <file>.pgm` (relative to the YAML file)",
        "resolution": "add `resolution: <metres per pixel>`",
        "origin": "add `origin: [x, y, 0.0]` (the lower-left pixel's corner in metres)",
        "occupied_thresh": "add `occupied_thresh: 0.65`",
        "free_thresh": "add `free_thresh: 0.196`",
    }


class SegmentTable(FileModel):
    """One ``[[segments]]`` table of a commands file: a body velocity held for a time."""

    name: StrictStr | None = None
    duration_s: Number = Field(gt=0.0)
    vx: Number = 0.0
    vy: Number = 0.0
    wz: Number = 0.0


class CommandsFile(FileModel):
    """A commands file: the ``[[segments]]`` in order."""

    segments: list[SegmentTable] = Field(min_length=1)
    hints: ClassVar[dict[str, str]] = {
        "segments": "add at least one [[segments]] table with duration_s (and vx, vy, wz)"
    }


# ---------------------------------------------------------------------------------------
# Layouts made from the type hints of settings (dataclasses, constructors)
# ---------------------------------------------------------------------------------------
_SCALARS: dict[Any, Any] = {
    float: Number,
    int: StrictInt,
    bool: StrictBool,
    str: StrictStr,
}


def strict_type(annotation: Any) -> Any:
    """Return the file type of a Python type hint: strict scalars, lists for tuples.

    ``float`` takes a number (an int too, never a boolean or a string), ``int``, ``bool``
    and ``str`` only themselves; ``X | None`` also takes ``"none"``; a tuple or a
    sequence takes a TOML array; a ``Literal`` its values.
    """
    if annotation in _SCALARS:
        return _SCALARS[annotation]
    origin = get_origin(annotation)
    args = get_args(annotation)
    if origin is Literal:
        return annotation
    if origin in (UnionType, Union):
        members = [a for a in args if a is not type(None)]
        if len(members) == 1 and len(args) == 2:
            return Annotated[strict_type(members[0]) | None, BeforeValidator(_none_word)]
        raise TypeError(f"no file type for the union {annotation!r}")
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple[strict_type(args[0]), ...]  # type: ignore[misc]
        return tuple[tuple(strict_type(a) for a in args)]  # type: ignore[misc]
    if origin in (list, Sequence, collections.abc.Sequence):
        return tuple[strict_type(args[0]), ...]  # type: ignore[misc]
    raise TypeError(f"no file type for {annotation!r}")


def model_for(name: str, hints: Mapping[str, Any]) -> type[FileModel]:
    """Return a layout with one optional key per hint (absent keys are not set)."""
    fields: dict[str, Any] = {key: (strict_type(hint) | None, None) for key, hint in hints.items()}
    return create_model(name, __base__=FileModel, **fields)


# ---------------------------------------------------------------------------------------
# Documents
# ---------------------------------------------------------------------------------------
_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_\-.\" ]+?)\s*\]\]?\s*$")


def _code_of(line: str) -> str:
    """Return ``line`` without its comment and with the insides of strings blanked."""
    out: list[str] = []
    quote: str | None = None
    for ch in line:
        if quote is not None:
            if ch == quote:
                quote = None
                out.append(ch)
            else:
                out.append("_")
        elif ch in "\"'":
            quote = ch
            out.append(ch)
        elif ch == "#":
            break
        else:
            out.append(ch)
    return "".join(out)


@dataclass(frozen=True)
class _Section:
    """A ``[table]`` (or the top of the file) and the lines of its keys."""

    name: str
    occurrence: int
    header_line: int | None
    keys: dict[str, int] = field(default_factory=dict)


def _sections(text: str) -> list[_Section]:
    """Index the headers and keys of a TOML text (comments, strings, multi-line arrays)."""
    sections = [_Section("", 0, None)]
    counts: dict[str, int] = {}
    depth = 0  # bracket depth of a multi-line value
    for number, raw in enumerate(text.splitlines(), start=1):
        code = _code_of(raw)
        if depth == 0:
            header = _HEADER.match(code)
            if header:
                name = header.group(2).replace('"', "").replace(" ", "")
                counts[name] = counts.get(name, -1) + 1
                sections.append(_Section(name, counts[name], number))
                continue
            key = re.match(r"^\s*\"?([A-Za-z0-9_\-]+)\"?\s*=", code)
            if key and key.group(1) not in sections[-1].keys:
                sections[-1].keys[key.group(1)] = number
        depth = max(
            0, depth + code.count("[") + code.count("{") - code.count("]") - code.count("}")
        )
    return sections


@dataclass(frozen=True)
class Document:
    """A parsed TOML file (or mapping): where it came from, its text and its data.

    Attributes
    ----------
    kind
        What the file is, for messages (``"robot file"``, ``"scenario file"``, ...).
    source
        The file's path (or another label).
    text
        The file's text ("" for data that came without one: no line numbers then).
    data
        The parsed TOML.
    """

    kind: str
    source: str
    text: str
    data: Mapping[str, Any]

    @staticmethod
    def where(loc: Loc) -> str:
        """Return the key path of ``loc``, e.g. ``goals[1].y_m``."""
        out = ""
        for part in loc:
            out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
        return out

    def line(self, loc: Loc) -> int | None:
        """Return the 1-based line of the value at ``loc`` (else of its table), or None."""
        if not self.text:
            return None
        sections = _sections(self.text)
        names = {(s.name, s.occurrence): s for s in sections}
        best: tuple[_Section, str | None] | None = None
        # the deepest table that the loc names, then its key
        for cut in range(len(loc), -1, -1):
            head, rest = loc[:cut], loc[cut:]
            index = 0
            last = head[-1] if head else None
            if isinstance(last, int):
                head, index = head[:-1], last
            if not all(isinstance(p, str) for p in head):
                continue
            section = names.get((".".join(str(p) for p in head), index))
            if section is not None:
                key = rest[0] if rest and isinstance(rest[0], str) else None
                best = (section, key)
                break
        if best is None:
            return None
        section, key = best
        if key is not None and key in section.keys:
            return section.keys[key]
        return section.header_line

    def error(self, loc: Loc, message: str) -> ConfigurationError:
        """Return an error that names the file, the key path of ``loc`` and its line."""
        line = self.line(loc)
        at = f", line {line}" if line is not None else ""
        keys = [part for part in loc if isinstance(part, str)]
        if keys and message.startswith(f"{keys[-1]}: "):
            # a settings class's own error names its field; the path already says it
            message = message[len(keys[-1]) + 2 :]
        return ConfigurationError(
            f"{self.kind} {self.source}{at}: {self.where(loc) or 'file'}: {message}"
        )


def parse_toml(text: str, source: str, kind: str) -> Document:
    """Parse TOML text into a :class:`Document`; invalid TOML names its line and column."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(
            f"{kind} {source}: not valid TOML: {exc}; fix the syntax"
        ) from exc
    return Document(kind, source, text, data)


def read_toml(path: str | Path, kind: str) -> Document:
    """Read and parse a TOML file.

    Raises
    ------
    ConfigurationError
        When the file cannot be read, is not UTF-8 text or is not valid TOML.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigurationError(f"{kind} {path}: cannot be read ({exc})") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        bad = raw[exc.start : exc.start + 1]
        raise ConfigurationError(
            f"{kind} {path}: is not UTF-8 text (byte {exc.start}: {bad!r}); save it as UTF-8"
        ) from exc
    return parse_toml(text, str(path), kind)


M = TypeVar("M", bound=BaseModel)


def validate(model: type[M], document: Document, data: Any = None, loc: Loc = ()) -> M:
    """Return ``data`` (default: the whole document) checked against ``model``.

    ``loc`` is where ``data`` sits in the document (for a table checked on its own).

    Raises
    ------
    ConfigurationError
        At the first problem, naming the file, the key path and its line.
    """
    value = document.data if data is None else data
    try:
        return model.model_validate(value)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        # an unknown key first: a misspelt key also shows up as a missing one
        first = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
        where = loc + tuple(first["loc"])
        raise document.error(where, _message(model, first, where[len(loc) :])) from None


def _model_at(model: type[BaseModel], loc: Sequence[str | int]) -> type[BaseModel] | None:
    """Return the model of the table that holds the last key of ``loc`` (or None)."""
    current: Any = model
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        info = getattr(current, "model_fields", {}).get(part)
        if info is None:
            return None
        current = _inner_model(info.annotation)
        if current is None:
            return None
    return current if isinstance(current, type) and issubclass(current, BaseModel) else None


def _inner_model(annotation: Any) -> type[BaseModel] | None:
    """Return the model inside ``T``, ``T | None`` or ``list[T]`` (or None)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _inner_model(arg)
        if found is not None:
            return found
    return None


#: What to write instead of a value of the wrong type, per pydantic error type.
_EXAMPLES = {"float_type": "1.0", "int_type": "3", "bool_type": "true", "string_type": '"text"'}


def _shown(value: Any) -> str:
    """Return a value as the file wrote it, with what it is when that is the mistake."""
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, str):
        return f"{value!r} (a string)"
    if isinstance(value, Mapping):
        return "a table"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _message(model: type[BaseModel], error: Any, loc: Sequence[str | int]) -> str:
    """Return a message for one pydantic error that says what to write instead."""
    kind, value = error["type"], error.get("input")
    owner = _model_at(model, loc)
    key = next((p for p in reversed(loc) if isinstance(p, str)), "")
    hint = getattr(owner, "hints", {}).get(key) if owner is not None else None
    ctx = error.get("ctx") or {}
    if kind == "extra_forbidden":
        fields = list(owner.model_fields) if owner is not None else []
        what = "table" if isinstance(value, dict) else "key"
        close = difflib.get_close_matches(key, fields, n=1)
        guess = f"did you mean {close[0]}? " if close else ""
        return (
            f"unknown {what}; {guess}allowed: {', '.join(fields)}" if fields else f"unknown {what}"
        )
    if kind == "missing":
        return f"missing; {hint}" if hint else f"missing; add `{key} = ...`"
    if kind in ("too_short", "too_long"):
        return hint or error["msg"]
    expected = {
        "float_type": "a number",
        "int_type": "an integer",
        "bool_type": "true or false",
        "string_type": "a string",
        "list_type": "a list",
        "tuple_type": "a list",
        "model_type": "a table",
        "dict_type": "a table",
        "model_attributes_type": "a table",
    }.get(kind)
    if expected is not None:
        if hint and not hint.startswith("add "):
            # a hint that describes the value says what is expected (one that says what to
            # add is for a missing key)
            expected = hint
        example = _EXAMPLES.get(kind) if loc and isinstance(loc[-1], str) else None
        fix = f"; write e.g. {key} = {example}" if example else ""
        if expected == "a table" and key:
            header = f"[{key}]" if loc and isinstance(loc[-1], str) else f"[[{key}]]"
            fix = f"; write a {header} table with its keys"
        return f"expected {expected}, got {_shown(value)}{fix}"
    if kind == "finite_number":
        return f"must be finite, got {value!r}; write a finite number"
    if kind in ("greater_than", "greater_than_equal", "less_than_equal", "less_than"):
        bound = {
            "greater_than": "> {gt}",
            "greater_than_equal": ">= {ge}",
            "less_than_equal": "<= {le}",
            "less_than": "< {lt}",
        }[kind].format(**ctx)
        return f"must be {bound}, got {value!r}"
    return str(error["msg"])
