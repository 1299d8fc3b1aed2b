"""Typed configuration models: the one way a scenario, a tournament or an agent's parameters
are validated.

Every configurable thing declares a ``Config`` model (pydantic v2) next to its code: the
scenario's sections in ``marketsim.lab.scenario``, the tournament's in
``marketsim.lab.tournament.config``, each agent's parameters as its class's ``Params``
(``agents.rules``, ``agents.ddpg``, ``agents.pi_ddpg``). A model is strict and closed:

- unknown keys are an error naming the closest known key (``unknown key 'rato'; did you mean
  'ratio'?``), at every level;
- each field's type and range is one rule (``Integer``, ``Number``, ``Flag``, ``Text``,
  ``Choice``, ``Integers``): ``true`` is not an integer, ``"3"`` is not a number, a number's
  interval is written once and worded the same everywhere (``must lie in [0, 1], got 1.5``);
- ``validate(Model, data)`` turns pydantic's errors into one ``ConfigError`` whose text is
  ``"<dotted path>: <problem>"`` (``platforms.platform_2.params.ratio: must lie in [0, 1],
  got 1.5``), the first error in the order of the fields.

A validator that knows a finer path raises ``ConfigError(field, problem)`` with ``field``
relative to the model it validates; ``validate`` prefixes the model's own place. The tables of
``docs/scenarios.md`` are generated from the models (``markdown_table``), so the documented
keys, defaults and ranges are the validated ones.

This module imports pydantic and the standard library only: the agents and the harness both
build on it.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from pathlib import Path
from typing import Annotated, Any, ClassVar

from pydantic import (
    BaseModel,
    ConfigDict,
    ModelWrapValidatorHandler,
    PlainValidator,
    ValidationError,
    ValidationInfo,
    model_validator,
)
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined


class ConfigError(ValueError):
    """An invalid configuration. ``str(err)`` is ``"<dotted field path>: <problem>"``.

    Attributes:
        field: dotted path of the bad field (``platforms.platform_2.params.ratio``); empty when
            the problem concerns the whole file (missing file, YAML syntax) or the value itself.
        problem: what is wrong, without the path.
        file: the file, when known.
    """

    def __init__(self, field: str, problem: str, file: str | Path | None = None) -> None:
        self.field = field
        self.problem = problem
        self.file = None if file is None else Path(file)
        super().__init__(f"{field}: {problem}" if field else problem)


# --------------------------------------------------------------------------- wording


def type_name(value: Any) -> str:
    """How an error message names what was found: ``an integer (3)``, ``a list``, ``null``."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, Integral):
        return f"an integer ({value})"
    if isinstance(value, Real):
        return f"a number ({value})"
    if isinstance(value, str):
        return f"a string ({value!r})"
    if isinstance(value, list | tuple):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def unknown_message(key: str, known: Sequence[str], what: str) -> str:
    """``unknown key 'x'; did you mean 'y'? (known: ...)``, the closest known name suggested."""
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    listing = ", ".join(known) if known else "none"
    return f"unknown {what} {key!r}{hint} (known: {listing})"


def join_path(path: str, key: str) -> str:
    """The dotted path of ``key`` inside ``path`` (``key`` alone at the top level; an index
    ``[k]`` joins without a dot)."""
    if not path:
        return key
    if not key:
        return path
    return f"{path}{key}" if key.startswith("[") else f"{path}.{key}"


# --------------------------------------------------------------------------- rules


@dataclass(frozen=True)
class Rule:
    """The type and range of one field: its check, and how the docs write it.

    Attributes:
        type_text: the type as the docs' tables write it (``integer``, ``number``, ...).
        range_text: the range, as the docs and the error messages write it (``>= 1``,
            ``in [0, 1]``), or empty.
        check: value -> the validated value (normalised to a plain Python type); raises
            ``ConfigError("", problem)``.
    """

    type_text: str
    range_text: str
    check: Callable[[Any], Any]


def rule_type(rule: Rule, python_type: Any, optional: bool = False) -> Any:
    """A field type checked by ``rule`` (a model's annotation: ``Seeds = rule_type(...)``);
    ``optional``: or null. The rules below are made this way; a model may make its own."""

    def check(value: Any) -> Any:
        return None if optional and value is None else rule.check(value)

    shown = Rule(
        f"{rule.type_text} or null" if optional else rule.type_text, rule.range_text, check
    )
    typ = python_type | None if optional else python_type
    return Annotated[typ, PlainValidator(check, json_schema_input_type=typ), shown]


def check_integer(value: Any, minimum: int | None = None, maximum: int | None = None) -> int:
    """An integer (not a boolean: ``true`` for a count is a mistake), within the bounds."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ConfigError("", f"must be an integer, got {type_name(value)}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ConfigError("", f"must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ConfigError("", f"must be <= {maximum}, got {value}")
    return value


def _interval_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    def num(x: float) -> str:
        return str(int(x)) if float(x).is_integer() else str(x)

    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{num(low)}, {num(high)}{')' if high_open else ']'}"
    if low is not None:
        return f"{'>' if low_open else '>='} {num(low)}"
    if high is not None:
        return f"{'<' if high_open else '<='} {num(high)}"
    return ""


def check_number(
    value: Any,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """A finite int or float (not a boolean, not a string), as a float, within the interval."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ConfigError("", f"must be a number, got {type_name(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError("", f"must be finite, got {value}")
    below = low is not None and (value <= low if low_open else value < low)
    above = high is not None and (value >= high if high_open else value > high)
    if below or above:
        text = _interval_text(low, high, low_open, high_open)
        verb = "must lie" if text.startswith("in ") else "must be"
        raise ConfigError("", f"{verb} {text}, got {value}")
    return value


def check_flag(value: Any) -> bool:
    """``true`` or ``false``."""
    if not isinstance(value, bool):
        try:  # numpy's bool is no bool subclass
            import numpy as np  # noqa: PLC0415 (only for this check; numpy is installed)

            if isinstance(value, np.bool_):
                return bool(value)
        except ImportError:  # pragma: no cover
            pass
        raise ConfigError("", f"must be true or false, got {type_name(value)}")
    return value


def check_text(value: Any) -> str:
    """A non-empty string."""
    if not isinstance(value, str) or not value.strip():
        raise ConfigError("", f"must be a non-empty string, got {type_name(value)}")
    return value


def Integer(  # noqa: N802 (a type, written like one)
    minimum: int | None = None, maximum: int | None = None, *, optional: bool = False
) -> Any:
    """An integer field, ``>= minimum`` and ``<= maximum`` where given; ``optional``: or null."""
    parts = [f">= {minimum}" if minimum is not None else "", f"<= {maximum}" if maximum else ""]
    rule = Rule(
        "integer",
        " and ".join(p for p in parts if p),
        lambda v: check_integer(v, minimum, maximum),
    )
    return rule_type(rule, int, optional)


def Number(  # noqa: N802
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    optional: bool = False,
) -> Any:
    """A finite number field in the interval from ``low`` to ``high`` (either may be None;
    ``low_open`` / ``high_open`` exclude the bound); ``optional``: or null."""
    rule = Rule(
        "number",
        _interval_text(low, high, low_open, high_open),
        lambda v: check_number(v, low, high, low_open, high_open),
    )
    return rule_type(rule, float, optional)


def Flag() -> Any:  # noqa: N802
    """A boolean field."""
    return rule_type(Rule("boolean", "", check_flag), bool, False)


def Text(*, optional: bool = False) -> Any:  # noqa: N802
    """A non-empty string field; ``optional``: or null."""
    return rule_type(Rule("string", "", check_text), str, optional)


def Choice(options: Sequence[str], *, optional: bool = False) -> Any:  # noqa: N802
    """A string field that is one of ``options``; ``optional``: or null."""
    options = tuple(options)

    def check(value: Any) -> str:
        if not isinstance(value, str) or value not in options:
            shown = repr(value) if isinstance(value, str) else type_name(value)
            close = difflib.get_close_matches(value, options, n=1) if isinstance(value, str) else []
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError("", f"must be one of {', '.join(options)}, got {shown}{hint}")
        return value

    return rule_type(
        Rule("string", "one of " + ", ".join(f"`{o}`" for o in options), check), str, optional
    )


def Mapping() -> Any:  # noqa: N802
    """A mapping with string keys whose values another model checks (an agent's ``params``);
    ``null`` is an empty mapping."""

    def check(value: Any) -> dict[str, Any]:
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise ConfigError("", f"must be a mapping, got {type_name(value)}")
        for key in value:
            if not isinstance(key, str):
                raise ConfigError(str(key), f"keys must be strings, got {type_name(key)}")
        return dict(value)

    return rule_type(Rule("mapping", "", check), dict[str, Any], False)


def Integers(minimum: int | None = None, *, empty: bool = False) -> Any:  # noqa: N802
    """A list of integers, each ``>= minimum`` where given; non-empty unless ``empty``."""
    what = "list of integers" if empty else "non-empty list of integers"

    def check(value: Any) -> list[int]:
        listed = not isinstance(value, str | bytes) and isinstance(value, Sequence)
        if not listed or not (value or empty):
            raise ConfigError("", f"must be a {what}{_at_least(minimum)}, got {value!r}")
        out = []
        for item in value:
            try:
                out.append(check_integer(item, minimum))
            except ConfigError:
                raise ConfigError(
                    "", f"must be a {what}{_at_least(minimum)}, got {value!r}"
                ) from None
        return out

    rule = Rule("list of integers", f"each >= {minimum}" if minimum is not None else "", check)
    return rule_type(rule, list[int], False)


def _at_least(minimum: int | None) -> str:
    return "" if minimum is None else f" >= {minimum}"


# --------------------------------------------------------------------------- models


class Config(BaseModel):
    """Base of every configuration model: frozen, strict, closed.

    A mapping is expected; keys must be strings and known fields (near misses suggested).
    ``null`` for a section (a key written with nothing after it) is an empty mapping.
    Subclasses declare fields with the rules above and ``Field(default, description=...)``;
    ``json_schema_extra={"shown": "..."}`` gives the docs' default column a word instead of
    the value (``"the file's stem"``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    # Keys accepted besides the fields (a subclass's before-validator consumes them).
    EXTRA_KEYS: ClassVar[tuple[str, ...]] = ()

    @model_validator(mode="before")
    @classmethod
    def _closed_mapping(cls, data: Any) -> Any:
        if isinstance(data, cls):
            return data
        if data is None:
            return {}
        if not isinstance(data, dict):
            raise ConfigError("", f"must be a mapping, got {type_name(data)}")
        known = tuple(cls.model_fields) + cls.EXTRA_KEYS
        for key in data:
            if not isinstance(key, str):
                raise ConfigError(str(key), f"keys must be strings, got {type_name(key)}")
            if key not in known:
                raise ConfigError(key, unknown_message(key, known, "key"))
        return cls._prepare(data)

    @classmethod
    def _prepare(cls, data: dict[str, Any]) -> dict[str, Any]:
        """Hook: the checked mapping, rewritten before the fields are validated."""
        return data

    @model_validator(mode="wrap")
    @classmethod
    def _resolved(cls, data: Any, handler: ModelWrapValidatorHandler, info: ValidationInfo) -> Any:
        model = handler(data)
        if isinstance(data, cls):  # already validated (a default, or a model passed in)
            return model
        return cls._resolve(model, info, data)

    @classmethod
    def _resolve(cls, model: Any, info: ValidationInfo, given: Any) -> Any:
        """Hook: checks across fields and against the validation context (``validate``'s
        ``context``) once the fields are valid; may ``settle`` resolved values. ``given``
        is the raw data."""
        return model

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        """Each field's default (``PydanticUndefined`` for a required one)."""
        return {name: default_of(info) for name, info in cls.model_fields.items()}


def settle(model: BaseModel, **values: Any) -> BaseModel:
    """Set resolved fields on a model its own validator is finishing (a frozen model refuses
    attribute assignment; nobody holds the instance yet). Returns the model."""
    for name, value in values.items():
        if name not in type(model).model_fields:
            raise AttributeError(f"{type(model).__name__} has no field {name!r}")
        model.__dict__[name] = value
    return model


def default_of(info: FieldInfo) -> Any:
    """A field's default value (its factory called), or ``PydanticUndefined``."""
    if info.default_factory is not None:
        return info.default_factory()  # type: ignore[call-arg]
    return info.default


def validate(
    model: type[Config],
    data: Any,
    *,
    error: Callable[[str, str], Exception] = ConfigError,
    context: dict[str, Any] | None = None,
    prefix: str = "",
) -> Any:
    """``model`` validated from ``data``; the first problem raised as ``error(path, problem)``.

    Args:
        model: the model class.
        data: the parsed data (a mapping, or an instance of the model).
        error: the exception class (``ScenarioError``, ``TournamentError``, ...).
        context: passed to the model's validators (``ValidationInfo.context``).
        prefix: the dotted path of ``data`` in a larger file, put before every error's path.
    """
    try:
        return model.model_validate(data, context=context)
    except ValidationError as err:
        path, problem = explain(err)
        raise error(join_path(prefix, path), problem) from None


def explain(err: ValidationError) -> tuple[str, str]:
    """The dotted path and the problem of a validation error's first entry."""
    first = err.errors(include_url=False)[0]
    path = ""
    for part in first["loc"]:
        if part == "[key]":
            continue
        path = join_path(path, f"[{part}]" if isinstance(part, int) else str(part))
    cause = (first.get("ctx") or {}).get("error")
    if isinstance(cause, ConfigError):
        return join_path(path, cause.field), cause.problem
    if first["type"] == "missing":
        return path, "missing"
    if first["type"] == "extra_forbidden":
        return path, "unknown key"
    return path, str(first["msg"])


# --------------------------------------------------------------------------- docs


def rule_of(info: FieldInfo) -> Rule | None:
    """The ``Rule`` a field was declared with, if any."""
    return next((m for m in info.metadata if isinstance(m, Rule)), None)


def markdown_table(model: type[Config], *, names: Sequence[str] | None = None) -> str:
    """The docs' table of a model's keys: key, type, default, range and meaning."""
    rows = ["| key | type | default | range / meaning |", "|---|---|---|---|"]
    for name in names or model.model_fields:
        info = model.model_fields[name]
        rows.append(
            f"| `{name}` | {field_type(info)} | {field_default(info)} | {field_meaning(info)} |"
        )
    return "\n".join(rows)


def field_type(info: FieldInfo) -> str:
    """A field's type as the docs write it."""
    rule = rule_of(info)
    if rule is not None:
        return rule.type_text
    extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
    return str(extra.get("type", "mapping"))


def field_default(info: FieldInfo) -> str:
    """A field's default as the docs write it (``**required**`` if there is none)."""
    extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
    if "shown" in extra:
        return str(extra["shown"])
    default = default_of(info)
    if default is PydanticUndefined:
        return "**required**"
    if default is None:
        return "`null`"
    if isinstance(default, bool):
        return f"`{str(default).lower()}`"
    if isinstance(default, tuple | list):
        return "`[" + ", ".join(str(v) for v in default) + "]`"
    if isinstance(default, BaseModel):
        return "all defaults"
    return f"`{default}`"


def field_meaning(info: FieldInfo) -> str:
    """A field's range and description, as one table cell."""
    rule = rule_of(info)
    scope = rule.range_text.removeprefix("in ") if rule else ""
    text = info.description or ""
    if scope:
        text = f"{scope}: {text}" if text else scope
    return text.replace("\n", " ").replace("|", "\\|")
