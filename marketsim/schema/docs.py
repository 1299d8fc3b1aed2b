"""How the docs write a model's fields: the key tables of ``docs/*.md``
(``marketsim.lab.docs_tables`` puts them in place). ``marketsim.schema`` re-exports them.
"""

from __future__ import annotations

from collections.abc import Sequence

from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from marketsim.schema.models import Config, default_of
from marketsim.schema.rules import Rule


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
