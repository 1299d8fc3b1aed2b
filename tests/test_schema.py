"""The configuration models: one rule per field, worded one way, and docs generated from them."""

from __future__ import annotations

import math

import pytest
from gymnasium import spaces

import agents
from marketsim.core.fares import Fares
from marketsim.lab import docs_tables
from marketsim.lab.scenario import FaresConfig
from marketsim.schema import Config, ConfigError, Integer, Name, Number, Seeds, validate


class Inner(Config):
    ratio: Number(0, 1) = 0.3


class Outer(Config):
    count: Integer(1) = 1
    inner: Inner = Inner()
    by_name: dict[str, Inner] = {}


@pytest.mark.parametrize(
    ("data", "path", "problem"),
    [
        ({"cout": 2}, "cout", "unknown key 'cout'; did you mean 'count'?"),
        ({"count": True}, "count", "must be an integer, got a boolean (true)"),
        ({"count": 0}, "count", "must be >= 1, got 0"),
        ({"inner": {"rato": 1}}, "inner.rato", "did you mean 'ratio'?"),
        ({"inner": {"ratio": "0.3"}}, "inner.ratio", "must be a number, got a string ('0.3')"),
        ({"inner": {"ratio": math.inf}}, "inner.ratio", "must be finite"),
        ({"by_name": {"a": {"ratio": 1.5}}}, "by_name.a.ratio", "must lie in [0, 1], got 1.5"),
        ({"inner": [1]}, "inner", "must be a mapping, got a list"),
        ([1], "", "must be a mapping, got a list"),
    ],
)
def test_errors_name_the_path_and_word_the_rule(data, path: str, problem: str) -> None:
    with pytest.raises(ConfigError) as caught:
        validate(Outer, data, prefix="")
    assert caught.value.field == path
    assert problem in caught.value.problem


class Named(Config):
    name: Name(optional=True) = None
    seeds: Seeds() = [0]
    by_name: dict[Name(), int] = {}


@pytest.mark.parametrize(
    ("data", "seeds"),
    [
        ({"seeds": "0-2,9"}, [0, 1, 2, 9]),
        ({"seeds": "5"}, [5]),
        ({"seeds": [3, 1]}, [3, 1]),
        ({"name": "lr_1e-4.b", "by_name": {"A-1": 2}}, [0]),
    ],
)
def test_seed_lists_and_names_read_one_way(data, seeds: list[int]) -> None:
    assert validate(Named, data).seeds == seeds


@pytest.mark.parametrize(
    ("data", "path", "problem"),
    [
        (
            {"seeds": "0-x"},
            "seeds",
            "seeds must read like 0-4 or 0,3,7, got '0-x'",
        ),
        ({"seeds": "3-1"}, "seeds", "ranges low-high, got '3-1'"),
        ({"seeds": "0-2,1"}, "seeds", "seed 1 is given twice in '0-2,1'"),
        ({"seeds": []}, "seeds", "must list at least one seed"),
        (
            {"seeds": 3},
            "seeds",
            "must be a list of seeds or a text like 0-4 or 0,3,7, got an integer (3)",
        ),
        ({"seeds": [0, True]}, "seeds[1]", "must be an integer, got a boolean (true)"),
        ({"seeds": [0, -1]}, "seeds[1]", "must be >= 0, got -1"),
        ({"seeds": [2, 0, 2]}, "seeds[2]", "duplicate seed 2"),
        ({"name": ".."}, "name", "must be a name of letters, digits, '_', '.', '-'"),
        ({"name": "-x"}, "name", "(a letter or digit first), got '-x'"),
        ({"name": "a b"}, "name", "got 'a b'"),
        ({"name": 3}, "name", "got an integer (3)"),
        ({"by_name": {"a/b": 1}}, "by_name.a/b", "must be a name of letters"),
    ],
)
def test_a_bad_seed_list_or_name_is_one_rule_worded_one_way(data, path: str, problem: str) -> None:
    with pytest.raises(ConfigError) as caught:
        validate(Named, data)
    assert caught.value.field == path
    assert problem in caught.value.problem


def test_a_prefix_places_the_model_in_its_file() -> None:
    with pytest.raises(ConfigError) as caught:
        validate(Outer, {"count": 0}, prefix="section")
    assert str(caught.value) == "section.count: must be >= 1, got 0"


@pytest.mark.parametrize("name", ["base", "per_distance", "discount_factor"])
@pytest.mark.parametrize("value", [-1.0, -1e-9, 0.0, 1e-9, 0.5, 1.0, 1.0 + 1e-9, 2.0])
def test_the_fares_model_accepts_what_the_world_accepts(name: str, value: float) -> None:
    """One rule per field: the scenario's fares take exactly the values ``Fares`` takes."""
    try:
        Fares(**{name: value})
        world = True
    except ValueError:
        world = False
    try:
        validate(FaresConfig, {name: value})
        config = True
    except ConfigError:
        config = False
    assert config == world, (name, value)


def test_agents_make_validates_through_the_kinds_model() -> None:
    obs, act = spaces.Box(-1, 1, (3,)), spaces.Box(0, 1, (2,))
    with pytest.raises(agents.ParamsError) as caught:
        agents.make("fixed_ratio", obs, act, ratio=1.5)
    assert (caught.value.field, str(caught.value)) == (
        "ratio",
        "fixed_ratio: ratio: must lie in [0, 1], got 1.5",
    )
    agent = agents.make("fixed_ratio", obs, act, ratio=1)
    assert agent.params == {"ratio": 1.0} and agent.config == agents.param_model("fixed_ratio")(
        ratio=1.0
    )
    assert set(agents.param_names("pi_ddpg")) == set(agents.param_model("pi_ddpg").model_fields)


def test_the_docs_tables_are_generated_from_the_models() -> None:
    assert docs_tables.stale() == [], "run: python -m marketsim.lab.docs_tables"
    text = (docs_tables.DOCS / "scenarios.md").read_text()
    for name in agents.param_names("ddpg"):
        assert f"| `ddpg` | `{name}` |" in text
