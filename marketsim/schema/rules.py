"""The rules of the fields: the check of each type and range, and how a problem is worded
(``ConfigError``, ``type_name``, ``unknown_message``). ``marketsim.schema`` re-exports them.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from pathlib import Path
from typing import Annotated, Any

from pydantic import PlainValidator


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
    below = minimum is not None and value < minimum
    above = maximum is not None and value > maximum
    if below or above:
        raise ConfigError("", f"must {_integer_range(minimum, maximum)}, got {value}")
    return value


def _integer_range(minimum: int | None, maximum: int | None) -> str:
    """``lie in [1, 255]``, ``be >= 1``, ``be <= 9``: an integer's range, worded as a
    number's."""
    if minimum is not None and maximum is not None:
        return f"lie in [{minimum}, {maximum}]"
    return f"be >= {minimum}" if minimum is not None else f"be <= {maximum}"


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
    bounded = minimum is not None or maximum is not None
    scope = _integer_range(minimum, maximum).split(" ", 1)[1] if bounded else ""
    rule = Rule("integer", scope, lambda v: check_integer(v, minimum, maximum))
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


def Text(*, optional: bool = False, empty: bool = False) -> Any:  # noqa: N802
    """A non-empty string field (``empty``: or the empty string); ``optional``: or null."""

    def check(value: Any) -> str:
        if empty and value == "":
            return value
        return check_text(value)

    return rule_type(Rule("string", "", check), str, optional)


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


SEEDS_FORM = "a list of seeds or a text like 0-4 or 0,3,7"


def parse_seeds(text: str) -> list[int]:
    """Seeds written ``"0-4"``, ``"0,3,7"`` or both (``"0-2,9"``), in that order: the text
    form of ``check_seeds`` (``marketsim run --seeds``, an experiment's ``seeds: 0-4``).

    Raises:
        ConfigError: (a ``ValueError``, with an empty ``field``) not in that form, a seed
            below 0, a range running backwards, or a seed given twice.
    """
    seeds: list[int] = []
    for part in str(text).split(","):
        first, dash, last = part.strip().partition("-")
        try:
            lo, hi = int(first), int(last) if dash else int(first)
        except ValueError:
            raise ConfigError("", f"seeds must read like 0-4 or 0,3,7, got {text!r}") from None
        if lo < 0 or hi < lo:
            raise ConfigError("", f"seeds must be integers >= 0, ranges low-high, got {text!r}")
        seeds.extend(range(lo, hi + 1))
    twice = next((s for k, s in enumerate(seeds) if s in seeds[:k]), None)
    if twice is not None:
        raise ConfigError("", f"seed {twice} is given twice in {text!r}")
    return seeds


def check_seeds(value: Any) -> list[int]:
    """Root seeds: a non-empty list of distinct integers >= 0, or their text form
    (``parse_seeds``). A bad item is named by its index (``[2]: duplicate seed 0``)."""
    if isinstance(value, str):
        return parse_seeds(value)
    if not isinstance(value, list | tuple):
        raise ConfigError("", f"must be {SEEDS_FORM}, got {type_name(value)}")
    if not value:
        raise ConfigError("", "must list at least one seed")
    seeds: list[int] = []
    for k, item in enumerate(value):
        try:
            seed = check_integer(item, minimum=0)
        except ConfigError as err:
            raise ConfigError(f"[{k}]", err.problem) from None
        if seed in seeds:
            raise ConfigError(f"[{k}]", f"duplicate seed {seed}")
        seeds.append(seed)
    return seeds


def Seeds() -> Any:  # noqa: N802
    """Root seeds (``check_seeds``): a list, or a text like ``0-4``."""
    return rule_type(
        Rule("list of integers or `0-4`", "each >= 0, distinct", check_seeds), list[int], False
    )


NAME_RULE = "letters, digits, `_`, `.`, `-` (a letter or digit first)"
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def check_name(value: Any) -> str:
    """A name that is also a file or folder name (an experiment's variants, a tournament's
    entrants): letters, digits, ``_``, ``.``, ``-``, beginning with a letter or digit (so
    never ``.``, ``..`` or an option's ``-x``)."""
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        shown = repr(value) if isinstance(value, str) else type_name(value)
        raise ConfigError(
            "",
            f"must be a name of letters, digits, '_', '.', '-' (a letter or digit first), "
            f"got {shown}",
        )
    return value


def Name(*, optional: bool = False) -> Any:  # noqa: N802
    """A name field (``check_name``); as a mapping's key type it checks the keys
    (``dict[Name(), ...]``); ``optional``: or null."""
    return rule_type(Rule("string", NAME_RULE, check_name), str, optional)
