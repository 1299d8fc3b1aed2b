"""Reading configuration files: the strict YAML loader that scenario files
(``marketsim.lab.scenario``), tournament and experiment files share, dotted ``KEY=VALUE``
settings (``marketsim run --set``, ``Scenario.with_``, an experiment's variants), and the
difference of two resolved configs. Their validation is the models' (``marketsim.schema``),
which word every bad field ``<dotted path>: <problem>``; a seed list's rule is
``schema.check_seeds``.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from marketsim.schema import ConfigError


class ScenarioError(ConfigError):
    """An invalid scenario (``marketsim.lab.scenario``)."""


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
# YAML 1.2 floats: PyYAML (YAML 1.1) reads ``1e-4`` as a string, wanting ``1.0e-4``.
StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def apply_settings(
    data: Any, settings: Sequence[str], error: type[ConfigError] = ScenarioError
) -> Any:
    """Parsed config data with ``KEY=VALUE`` settings applied, as ``marketsim run --set``
    gives them: KEY a dotted path (``platforms.platform_1.params.actor_lr``), VALUE read as
    YAML (``1e-4``, ``true``, ``[0, 1]``, ``null``). Sections missing on the way are created;
    the model then validates the result as it validates a file, so a misspelt key or a bad
    value is reported under its dotted path. ``data`` itself is left as it is.

    Raises:
        error: a setting not of the form KEY=VALUE, a VALUE that is not YAML, or a KEY that
            runs through a value that is not a section.
    """
    pairs = []
    for setting in settings:
        key, equals, text = setting.partition("=")
        if not equals or not all(key.strip().split(".")):
            raise error("", f"--set wants KEY=VALUE with a dotted KEY, got {setting!r}")
        try:
            value = yaml.load(text, Loader=StrictLoader)  # noqa: S506 (a SafeLoader subclass)
        except yaml.YAMLError:
            raise error(key, f"--set value is not YAML: {text!r}") from None
        pairs.append((key.strip(), value))
    return set_keys(data, pairs, error)


def set_keys(
    data: Any, pairs: Sequence[tuple[str, Any]], error: type[ConfigError] = ScenarioError
) -> Any:
    """A copy of parsed config data with each dotted ``key`` set to its ``value`` (sections
    missing on the way created; a copy: ``data`` and the values are left as they are).

    Raises:
        error: a key that is empty or runs through a value that is not a section.
    """
    out = copy.deepcopy(data) if isinstance(data, dict) else {}
    for key, value in pairs:
        parts = key.split(".")
        if not all(parts):
            raise error("", f"not a dotted key: {key!r}")
        node = out
        for depth, part in enumerate(parts[:-1]):
            if node.get(part) is None:
                node[part] = {}
            elif not isinstance(node[part], dict):
                where = ".".join(parts[: depth + 1])
                raise error(where, f"is not a section, so {key} cannot be set in it")
            node = node[part]
        node[parts[-1]] = copy.deepcopy(value)
    return out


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
