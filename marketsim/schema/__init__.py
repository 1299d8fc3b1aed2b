"""Typed configuration models: the one way a scenario, a tournament or an agent's parameters
are validated.

Every configurable thing declares a ``Config`` model (pydantic v2) next to its code: the
scenario's sections in ``marketsim.lab.scenario``, the tournament's in
``marketsim.lab.tournament.config``, each agent's parameters as its class's ``Params``
(``agents.rules``, ``agents.ddpg``, ``agents.pi_ddpg``). A model is strict and closed:

- unknown keys are an error naming the closest known key (``unknown key 'rato'; did you mean
  'ratio'?``), at every level;
- each field's type and range is one rule (``Integer``, ``Number``, ``Flag``, ``Text``,
  ``Choice``, ``Integers``, ``Seeds``, ``Name``): ``true`` is not an integer, ``"3"`` is not a
  number, a number's interval is written once and worded the same everywhere (``must lie in
  [0, 1], got 1.5``); a seed list (``0-4`` or a list) and a name that names a file are read
  and worded one way by every file that has them;
- ``validate(Model, data)`` turns pydantic's errors into one ``ConfigError`` whose text is
  ``"<dotted path>: <problem>"`` (``platforms.platform_2.params.ratio: must lie in [0, 1],
  got 1.5``), the first error in the order of the fields.

A validator that knows a finer path raises ``ConfigError(field, problem)`` with ``field``
relative to the model it validates; ``validate`` prefixes the model's own place. The tables of
``docs/scenarios.md`` are generated from the models (``markdown_table``), so the documented
keys, defaults and ranges are the validated ones.

The package imports pydantic and the standard library only: the agents and the harness both
build on it. Its modules: ``rules`` (each field's check and the wording of problems),
``models`` (``Config``, ``validate``), ``docs`` (how the docs' tables write a model); every
public name is importable from ``marketsim.schema``.
"""

from marketsim.schema.docs import (
    field_default,
    field_meaning,
    field_type,
    markdown_table,
    rule_of,
)
from marketsim.schema.models import (
    Config,
    base_dir,
    default_of,
    explain,
    settle,
    validate,
)
from marketsim.schema.rules import (
    NAME_RULE,
    SEEDS_FORM,
    Choice,
    ConfigError,
    Flag,
    Integer,
    Integers,
    Mapping,
    Name,
    Number,
    Rule,
    Seeds,
    Text,
    check_flag,
    check_integer,
    check_name,
    check_number,
    check_seeds,
    check_text,
    join_path,
    parse_seeds,
    rule_type,
    type_name,
    unknown_message,
)

__all__ = [
    "base_dir",
    "Choice",
    "Config",
    "ConfigError",
    "Flag",
    "Integer",
    "Integers",
    "Mapping",
    "NAME_RULE",
    "Name",
    "Number",
    "Rule",
    "SEEDS_FORM",
    "Seeds",
    "Text",
    "check_flag",
    "check_integer",
    "check_name",
    "check_number",
    "check_seeds",
    "check_text",
    "default_of",
    "explain",
    "field_default",
    "field_meaning",
    "field_type",
    "join_path",
    "markdown_table",
    "parse_seeds",
    "rule_of",
    "rule_type",
    "settle",
    "type_name",
    "unknown_message",
    "validate",
]
