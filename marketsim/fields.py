"""Checked reading of configuration files: the YAML loader and the field checkers that
scenario files (``marketsim.scenario``) and tournament files (``marketsim.tournament.config``)
share, so both report a bad field in the same words: ``<dotted path>: <problem>``.

Each checker takes the value and its dotted path and returns the value, or raises
``ScenarioError`` naming the path.
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Any

import numpy as np
import yaml


class ConfigError(ValueError):
    """An invalid configuration file. ``str(err)`` is ``"<dotted field path>: <problem>"``.

    Attributes:
        field: dotted path of the bad field (``platforms.platform_2.params.ratio``); empty when
            the problem concerns the whole file (missing file, YAML syntax).
        problem: what is wrong, without the path.
        file: the file, when known.
    """

    def __init__(self, field: str, problem: str, file: str | Path | None = None) -> None:
        self.field = field
        self.problem = problem
        self.file = None if file is None else Path(file)
        super().__init__(f"{field}: {problem}" if field else problem)


class ScenarioError(ConfigError):
    """An invalid scenario (``marketsim.scenario``)."""


class StrictLoader(yaml.SafeLoader):
    """A SafeLoader that rejects duplicate keys, which PyYAML would silently overwrite."""


def _construct_mapping(loader: StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    loader.flatten_mapping(node)
    seen: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=deep)
        try:
            duplicate = key in seen
        except TypeError:  # unhashable key (a list): let the schema check reject it
            duplicate = False
        if duplicate:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        seen[key] = loader.construct_object(value_node, deep=deep)
    return seen


StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def type_name(value: Any) -> str:
    """How an error message names what was found: ``an integer (3)``, ``a list``, ``null``."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, int):
        return f"an integer ({value})"
    if isinstance(value, float):
        return f"a number ({value})"
    if isinstance(value, str):
        return f"a string ({value!r})"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def as_mapping(value: Any, path: str, known: tuple[str, ...] | None = None) -> dict[str, Any]:
    """``value`` as a mapping with string keys; unknown keys are an error if ``known`` is given.

    ``null`` (a key written with nothing after it) is an empty mapping.
    """
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ScenarioError(path or "(top level)", f"must be a mapping, got {type_name(value)}")
    for key in value:
        if not isinstance(key, str):
            raise ScenarioError(
                join_path(path, str(key)), f"keys must be strings, got {type_name(key)}"
            )
        if known is not None and key not in known:
            raise ScenarioError(join_path(path, key), unknown_message(key, known, "key"))
    return value


def unknown_message(key: str, known: tuple[str, ...] | list[str], what: str) -> str:
    """``unknown key 'x'; did you mean 'y'? (known: ...)``, the closest known name suggested."""
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    listing = ", ".join(known) if known else "none"
    return f"unknown {what} {key!r}{hint} (known: {listing})"


def join_path(path: str, key: str) -> str:
    """The dotted path of ``key`` inside ``path`` (``key`` alone at the top level)."""
    return f"{path}.{key}" if path else key


def as_int(value: Any, path: str, *, minimum: int | None = None) -> int:
    """An integer (not a boolean), at least ``minimum`` if given."""
    # bool is a subclass of int in Python; in a config, `true` for a count is a mistake.
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(path, f"must be an integer, got {type_name(value)}")
    if minimum is not None and value < minimum:
        raise ScenarioError(path, f"must be >= {minimum}, got {value}")
    return value


def as_number(value: Any, path: str) -> float:
    """A finite int or float, as a float."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(path, f"must be a number, got {type_name(value)}")
    value = float(value)
    if not np.isfinite(value):
        raise ScenarioError(path, f"must be finite, got {value}")
    return value


def as_bool(value: Any, path: str) -> bool:
    """``true`` or ``false``."""
    if not isinstance(value, bool):
        raise ScenarioError(path, f"must be true or false, got {type_name(value)}")
    return value


def as_str(value: Any, path: str) -> str:
    """A non-empty string."""
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError(path, f"must be a non-empty string, got {type_name(value)}")
    return value


def parse_seeds(text: str) -> list[int]:
    """A list of seeds written ``"0-4"``, ``"0,3,7"`` or both (``"0-2,9"``), in that order.

    Raises:
        ValueError: not in that form, a seed below 0, a range running backwards, or a seed
            given twice.
    """
    seeds: list[int] = []
    for part in str(text).split(","):
        first, dash, last = part.strip().partition("-")
        try:
            lo, hi = int(first), int(last) if dash else int(first)
        except ValueError:
            raise ValueError(f"seeds must read like 0-4 or 0,3,7, got {text!r}") from None
        if lo < 0 or hi < lo:
            raise ValueError(f"seeds must be integers >= 0 with ranges low-high, got {text!r}")
        seeds.extend(range(lo, hi + 1))
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed is given twice in {text!r}")
    return seeds


def read_yaml(path: Path, what: str, error: type[ConfigError] = ScenarioError) -> Any:
    """The parsed content of the YAML file ``path`` (``{}`` for an empty file).

    Args:
        path: the file.
        what: what the file is, for messages (``"scenario"``, ``"tournament"``).
        error: the exception class to raise, called as ``error("", problem, path)``.

    Raises:
        error: the file is missing, a folder, unreadable, or not valid YAML (with the line and
            column), or holds a duplicate key.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error("", f"{what} file not found: {path}", path) from None
    except IsADirectoryError:
        raise error("", f"{what} path is a folder, not a file: {path}", path) from None
    except (OSError, UnicodeDecodeError) as err:
        raise error("", f"cannot read {what} file {path}: {err}", path) from None
    try:
        data = yaml.load(text, Loader=StrictLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = " ".join(str(s) for s in (err.context, err.problem) if s)
        raise error("", f"{path}: invalid YAML at {where}{problem}", path) from None
    except yaml.YAMLError as err:
        raise error("", f"{path}: invalid YAML: {err}", path) from None
    return {} if data is None else data


def differences(
    a: Any, b: Any, ignored: frozenset[str] | set[str] = frozenset()
) -> list[tuple[str, Any, Any]]:
    """Where two nested mappings (a config's ``to_dict``) differ, as (dotted path, value in
    a, value in b), in the order of the keys; paths in ``ignored`` and below are skipped."""
    found: list[tuple[str, Any, Any]] = []

    def walk(x: Any, y: Any, path: str) -> None:
        if path in ignored:
            return
        if isinstance(x, dict) and isinstance(y, dict):
            for key in dict.fromkeys([*x, *y]):
                walk(x.get(key), y.get(key), f"{path}.{key}" if path else str(key))
        elif x != y:
            found.append((path, x, y))

    walk(dict(a), dict(b), "")
    return found
