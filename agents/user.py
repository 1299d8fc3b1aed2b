"""Agents from outside the project: a class named by its module or its file, or a kind that an
installed package registers through the entry-point group ``marketsim.agents``.

Wherever a kind is accepted (``agents.make``, a scenario's or a tournament's ``agent:``), so is

- ``package.module:ClassName``: imported from the current environment (``sys.path``);
- ``path/to/file.py:ClassName``: the file imported once by its absolute path, under a stable
  module name of its own (``marketsim_user_<hash>_<stem>``), so its class is one object however
  often it is named. A relative path is relative to the working directory here; a scenario
  or tournament makes it relative to its YAML file's folder (``resolve_kind``);
- the name of an entry point of group ``marketsim.agents`` (value ``module:ClassName``) of an
  installed distribution, loaded on first use and listed by ``agents.kinds()``.

The class either subclasses ``agents.Agent`` (built as every kind is: spaces, seed, layout and
its parameters, validated by its ``Params`` model), or it is a plain object with ``act(obs)``
and optionally ``begin_episode()``, ``observe(obs, action, reward, next_obs, terminated,
truncated)`` and ``end_episode()``: ``PlainAgent`` then makes it one (see there). Such an
agent's ``kind`` is the resolved name (a file path absolute), so ``Agent.save`` and
``agents.load`` find the class again.

Whatever stops a name from giving a class (a malformed name, a missing file, an import error,
a missing class, a class without ``act``) is a ``ValueError`` of one line naming the cause.
"""

from __future__ import annotations

import difflib
import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pydantic import ConfigDict, model_validator

from agents import base
from agents.base import Agent, AgentParams, ObservationLayout, ParamsError
from marketsim.schema import ConfigError, type_name

ENTRY_POINT_GROUP = "marketsim.agents"
# What a host gives every agent; a plain class gets those its constructor names.
COMMON_ARGUMENTS = ("observation_space", "action_space", "seed", "layout")
_DOTTED = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")
CLASS_PATHS = "package.module:ClassName or path/to/file.py:ClassName"  # the two forms


def is_class_path(kind: str) -> bool:
    """Whether ``kind`` names a class by module or file (``a.b:C``, ``dir/f.py:C``): it holds
    a ``:``, which no registered kind or entry-point name does."""
    return ":" in kind


def resolve_kind(kind: str, base_dir: str | Path | None = None) -> str:
    """``kind`` as it is stored: a file path made absolute against ``base_dir`` (default:
    the working directory); every other kind unchanged.

    Raises:
        ValueError: a class path of neither form.
    """
    if not is_class_path(kind):
        return kind
    where, name = _split(kind)
    if not _is_file(where):
        return f"{where}:{name}"
    path = Path(where).expanduser()
    return f"{(Path(base_dir or Path.cwd()) / path).resolve()}:{name}"


# --------------------------------------------------------------------------- finding classes

_CLASSES: dict[str, type[Agent]] = {}  # resolved kind -> its agent class
_FILE_MODULES: dict[Path, ModuleType] = {}
_NAMED: set[type] = set()  # Agent subclasses whose ``kind`` this module set


def find(kind: str) -> type[Agent] | None:
    """The agent class behind a class path or an entry-point name; None for a kind that is
    neither (``agents.agent_class`` then reports it unknown).

    Raises:
        ValueError: one line: the name is malformed, the file is missing, the import failed
            (its exception's message), the class is missing or has no ``act``.
    """
    if not is_class_path(kind) and kind not in plugin_entry_points():
        return None
    kind = resolve_kind(kind)
    if kind not in _CLASSES:
        if is_class_path(kind):
            where, name = _split(kind)
            module = _import_file(Path(where)) if _is_file(where) else _import_module(where)
            target = _attribute(module, name, where)
        else:
            target = _load_entry_point(kind)
            where, _, name = plugin_entry_points()[kind].value.partition(":")
        _CLASSES[kind] = as_agent_class(target, kind, f"{name!r} of {where!r}")
    return _CLASSES[kind]


def as_agent_class(target: Any, kind: str, what: str) -> type[Agent]:
    """An ``Agent`` subclass for ``target``: itself if it is one (its ``kind`` set to
    ``kind`` unless registered under its own), else a ``PlainAgent`` around it.

    Raises:
        ValueError: ``target`` is not a class, or has no ``act`` of its own.
    """
    if not isinstance(target, type):
        raise ValueError(f"{what} is not a class but {type_name(target)}")
    if issubclass(target, Agent):
        if target.act is Agent.act:
            raise ValueError(f"class {what} does not define act(obs, explore=False)")
        if not base.is_registered(target) and target not in _NAMED:
            target.kind = kind  # so save() writes a name that finds the class again
            _NAMED.add(target)
        return target
    if not callable(getattr(target, "act", None)):
        raise ValueError(
            f"class {what} has no act method: subclass agents.Agent, or define act(obs)"
        )
    return PlainAgent.around(target, kind)


def _split(kind: str) -> tuple[str, str]:
    where, _, name = kind.strip().rpartition(":")
    if (
        not where
        or not _DOTTED.fullmatch(name)
        or not (_is_file(where) or _DOTTED.fullmatch(where))
    ):
        raise ValueError(f"agent {kind!r}: expected {CLASS_PATHS}")
    return where, name


def _is_file(where: str) -> bool:
    return where.endswith(".py") or "/" in where or "\\" in where or where.startswith("~")


def _one_line(err: BaseException) -> str:
    text = str(err) if isinstance(err, ImportError) else f"{type(err).__name__}: {err}"
    return " ".join(text.split())


def _import_module(name: str) -> ModuleType:
    try:
        return importlib.import_module(name)
    except Exception as err:  # whatever the module's own code raised
        raise ValueError(f"cannot import {name!r}: {_one_line(err)}") from None


def _import_file(path: Path) -> ModuleType:
    if path in _FILE_MODULES:
        return _FILE_MODULES[path]
    if not path.is_file():
        raise ValueError(f"agent file not found: {path}")
    digest = hashlib.sha1(str(path).encode()).hexdigest()[:12]
    stem = re.sub(r"\W", "_", path.stem)
    name = f"marketsim_user_{digest}_{stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ValueError(f"cannot import {str(path)!r}: not a Python source file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # before running it: dataclasses and pickle look it up there
    try:
        spec.loader.exec_module(module)
    except Exception as err:  # whatever the file's own code raised
        del sys.modules[name]
        raise ValueError(f"cannot import {str(path)!r}: {_one_line(err)}") from None
    _FILE_MODULES[path] = module
    return module


def _attribute(module: ModuleType, name: str, where: str) -> Any:
    value: Any = module
    for part in name.split("."):
        if not hasattr(value, part):
            own = sorted(
                n
                for n, v in vars(module).items()
                if isinstance(v, type) and v.__module__ == module.__name__
            )
            close = difflib.get_close_matches(name, own, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            listing = ", ".join(own) or "none"
            raise ValueError(f"{where!r} has no class {name!r}{hint} (it defines: {listing})")
        value = getattr(value, part)
    return value


# --------------------------------------------------------------------------- entry points


@cache
def plugin_entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    """The entry points of group ``marketsim.agents`` of the installed distributions, by
    name (the first of a name; names holding ``:`` and built-in kinds' names are left out).
    Read once per process."""
    try:
        found = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    except Exception:  # a distribution's broken metadata must not hide the built-in kinds
        return {}
    out: dict[str, importlib.metadata.EntryPoint] = {}
    for entry in found:
        if is_class_path(entry.name) or entry.name in base.kinds(plugins=False):
            continue
        out.setdefault(entry.name, entry)
    return out


def _load_entry_point(name: str) -> Any:
    entry = plugin_entry_points()[name]
    try:
        return entry.load()
    except Exception as err:  # whatever the plugin's own code raised
        raise ValueError(
            f"cannot load agent kind {name!r} ({distribution(entry)}, {entry.value}): "
            f"{_one_line(err)}"
        ) from None


def distribution(entry: importlib.metadata.EntryPoint) -> str:
    """``<name> <version>`` of the distribution an entry point comes from."""
    dist = getattr(entry, "dist", None)
    if dist is None:
        return "unknown distribution"
    return f"{dist.metadata['Name'] or dist.name} {dist.version}"


# --------------------------------------------------------------------------- plain classes


class OpenParams(AgentParams):
    """A plain class's parameters: any mapping with string keys, passed to its constructor,
    which checks them (``PlainAgent``)."""

    model_config = ConfigDict(extra="allow", frozen=True, strict=True)

    @model_validator(mode="before")
    @classmethod
    def _closed_mapping(cls, data: Any) -> Any:  # replaces Config's: any key is allowed
        if isinstance(data, cls):
            return data
        if data is None:
            return {}
        if not isinstance(data, dict):
            raise ConfigError("", f"must be a mapping, got {type_name(data)}")
        for key in data:
            if not isinstance(key, str):
                raise ConfigError(str(key), f"keys must be strings, got {type_name(key)}")
            if key in COMMON_ARGUMENTS:
                raise ConfigError(key, "is given by the host, not a parameter")
        return data


class PlainAgent(Agent):
    """An ``Agent`` around a plain class (``target``), one subclass per class (``around``).

    - Built with the kind's spaces, seed and layout, it constructs ``target(**params)``,
      adding those of ``observation_space``, ``action_space``, ``seed`` and ``layout`` that
      the constructor names. ``params`` is any mapping: an unknown or a missing keyword is a
      ``ParamsError`` naming it, as is a TypeError of the constructor.
    - ``act(obs, explore)`` calls ``target.act(obs)`` (with ``explore`` if it takes it) and
      returns a float32 array, which must have the action space's shape (a ValueError
      otherwise); keeping it inside the bounds is the class's business.
    - ``begin_episode()``, ``observe(...)``, ``end_episode()`` and ``close()`` are passed on
      where the class has them; ``observe`` gets ``reward_by_cell`` if it names it. A class
      with ``observe`` learns (``learn: true`` is allowed), others only act.
    - ``save`` writes the kind, the parameters, the spaces and the seed, not the object's
      state: a policy that must keep what it learned subclasses ``agents.Agent`` and
      declares its state (``checkpoint_state`` and ``restore_state``).
    """

    Params = OpenParams
    target: ClassVar[type] = object

    @classmethod
    def around(cls, target: type, kind: str) -> type[PlainAgent]:
        """The subclass of ``PlainAgent`` for ``target``, its kind ``kind``."""
        observe = getattr(target, "observe", None)
        body = {
            "kind": kind,
            "target": target,
            "learns": callable(observe),
            "__doc__": target.__doc__ or f"{target.__name__} (a plain class, adapted).",
            "__module__": __name__,
        }
        return type(target.__name__, (cls,), body)

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        **params: Any,
    ) -> None:
        super().__init__(observation_space, action_space, seed, layout, **params)
        self.params = dict(params)  # as given: the constructor is their only check
        values = (observation_space, action_space, seed, layout)
        common = dict(zip(COMMON_ARGUMENTS, values, strict=True))
        self.policy = _construct(type(self).target, self.kind, params, common)
        self._explore = "explore" in _names(self.policy.act)
        observe = getattr(self.policy, "observe", None)
        self._observe: Callable[..., Any] | None = observe if callable(observe) else None
        self._wants_cells = observe is not None and "reward_by_cell" in _names(observe)

    @property
    def uses_reward_by_cell(self) -> bool:
        return self._wants_cells

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        raw = self.policy.act(obs, explore=explore) if self._explore else self.policy.act(obs)
        shape = self.action_space.shape
        try:
            action = np.asarray(raw, dtype=np.float32)
        except (TypeError, ValueError):
            action = None
        if action is None or action.shape != shape:
            got = f"shape {action.shape}" if action is not None else type_name(raw)
            raise ValueError(
                f"{self.kind}: act returned an action of {got}; the action space's shape is {shape}"
            )
        return action

    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        reward_by_cell: np.ndarray | None = None,
    ) -> dict[str, float]:
        if self._observe is None:
            return {}
        extra = {"reward_by_cell": reward_by_cell} if self._wants_cells else {}
        stats = self._observe(obs, action, reward, next_obs, terminated, truncated, **extra)
        return dict(stats or {})

    def begin_episode(self) -> None:
        hook = getattr(self.policy, "begin_episode", None)
        if callable(hook):
            hook()

    def end_episode(self) -> dict[str, float]:
        hook = getattr(self.policy, "end_episode", None)
        return dict((hook() if callable(hook) else None) or {})

    def close(self) -> None:
        hook = getattr(self.policy, "close", None)
        if callable(hook):
            hook()


def _names(function: Any) -> set[str]:
    """The parameter names of a callable (empty when it has no signature to read)."""
    try:
        return set(inspect.signature(function).parameters)
    except (TypeError, ValueError):
        return set()


def _construct(target: type, kind: str, params: dict[str, Any], common: dict[str, Any]) -> Any:
    """``target(**params, **the common arguments it names)``; ``ParamsError`` for a keyword
    it does not take, one it needs and lacks, or a TypeError it raises."""
    try:
        signature = inspect.signature(target)
    except (TypeError, ValueError):  # no signature to read (a C type): try the call
        signature = None
    given = dict(params)
    if signature is not None:
        named = {
            n: p
            for n, p in signature.parameters.items()
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        }
        takes_any = any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values())
        own = [n for n in named if n not in COMMON_ARGUMENTS]
        for name in params:  # none of COMMON_ARGUMENTS: OpenParams refuses them
            if name not in named and not takes_any:
                listing = ", ".join(own) or "none"
                raise ParamsError(
                    kind, name, f"unknown parameter of {target.__name__}() (it takes: {listing})"
                )
        given.update({n: v for n, v in common.items() if n in named})
        for name, p in named.items():
            if p.default is p.empty and name not in given:
                raise ParamsError(kind, name, f"missing: {target.__name__}() requires it")
    try:
        return target(**given)
    except TypeError as err:
        raise ParamsError(kind, "", f"{target.__name__}(): {_one_line(err)}") from None


# --------------------------------------------------------------------------- the catalogue


@dataclass(frozen=True)
class KindInfo:
    """What ``marketsim agents`` shows of a kind.

    Attributes:
        kind: the name it is given by.
        source: where it comes from (``built-in (agents.rules)``, ``entry point of <dist>
            <version> (<module:Class>)``, ``module ...``, ``file ...``).
        doc: the first paragraph of its class's docstring, as one line.
        params: each parameter with its default (``"required"`` where it has none).
        error: why it cannot be loaded (a broken plugin), else None.
    """

    kind: str
    source: str
    doc: str = ""
    params: dict[str, Any] = field(default_factory=dict)
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "source": self.source,
            "doc": self.doc,
            "params": self.params,
            "error": self.error,
        }


def describe(kind: str) -> KindInfo:
    """The catalogue entry of one kind, a class path or an entry-point name; a kind that
    cannot be loaded is described with its error, not raised."""
    entry = plugin_entry_points().get(kind)
    if entry is not None:
        source = f"entry point of {distribution(entry)} ({entry.value})"
    elif is_class_path(kind):
        try:
            kind = resolve_kind(kind)
            source = ("file " if _is_file(_split(kind)[0]) else "module ") + _split(kind)[0]
        except ValueError as err:
            return KindInfo(kind, "class path", error=str(err))
    else:
        source = "built-in"
    try:
        cls = base.agent_class(kind)
    except ValueError as err:
        return KindInfo(kind, source, error=str(err))
    if source == "built-in":
        source = f"built-in ({cls.__module__})"
    text = inspect.cleandoc(vars(cls).get("__doc__") or "")  # its own, not inherited
    summary = " ".join(text.split("\n\n", 1)[0].split())
    return KindInfo(kind, source, summary, _defaults(cls))


def _defaults(cls: type[Agent]) -> dict[str, Any]:
    if issubclass(cls, PlainAgent):
        try:
            parameters = inspect.signature(cls.target).parameters.values()
        except (TypeError, ValueError):
            return {}
        return {
            p.name: "required" if p.default is p.empty else p.default
            for p in parameters
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
            and p.name not in COMMON_ARGUMENTS
        }
    defaults = cls.Params.defaults()
    return {
        name: "required" if type(value).__name__ == "PydanticUndefinedType" else value
        for name, value in defaults.items()
    }


def catalogue() -> list[KindInfo]:
    """Every kind ``agents.kinds()`` lists, described (``describe``); built-in first."""
    builtin = base.kinds(plugins=False)
    plugins = [k for k in base.kinds() if k not in builtin]
    return [describe(k) for k in (*builtin, *plugins)]


base.use_external(find, lambda: tuple(plugin_entry_points()))
