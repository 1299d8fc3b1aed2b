"""The base of every configuration model (``Config``) and ``validate``, which words a model's
first problem as one ``ConfigError``. ``marketsim.schema`` re-exports them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

from pydantic import (
    BaseModel,
    ConfigDict,
    ModelWrapValidatorHandler,
    ValidationError,
    ValidationInfo,
    model_validator,
)
from pydantic.fields import FieldInfo

from marketsim.schema.rules import ConfigError, join_path, type_name, unknown_message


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


def base_dir(info: ValidationInfo) -> Path:
    """The folder a file's relative paths are resolved against: ``validate``'s context key
    ``base_dir`` (the YAML file's folder), else the working directory."""
    context = info.context or {}
    return Path(context.get("base_dir") or Path.cwd())
