"""Scenario files: every rejection names the bad field; shipped scenarios load and round-trip."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml

import agents
from marketsim import profiles
from marketsim.lab.lineup import build_agent
from marketsim.lab.scenario import Scenario, ScenarioError, load_scenario, make_env
from marketsim.lab.seeding import agent_seed, episode_seed

SCENARIOS = sorted((Path(__file__).parents[1] / "scenarios").glob("*.yaml"))


def valid() -> dict[str, Any]:
    return {
        "name": "t",
        "seed": 0,
        "market": {"profile": "beijing", "horizon": 8, "patience": 1},
        "focal": "platform_1",
        "platforms": {
            "platform_1": {"agent": "always_accept"},
            "default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}},
        },
        "training": {"episodes": 2, "checkpoint_every": 1},
        "evaluation": {"episodes": 1},
        "output": {"dir": "runs"},
    }


def changed(path: str, value: Any) -> dict[str, Any]:
    """``valid()`` with the dotted ``path`` set to ``value`` (missing levels created)."""
    data = copy.deepcopy(valid())
    *parents, last = path.split(".")
    node = data
    for key in parents:
        node = node.setdefault(key, {})
    node[last] = value
    return data


def error_of(data: Any, tmp_path: Path | None = None) -> str:
    with pytest.raises(ScenarioError) as info:
        Scenario.from_dict(data, base_dir=tmp_path, name="t")
    return str(info.value)


REJECTIONS = [
    # unknown keys, at every level, with the closest known key suggested
    (changed("sed", 1), "sed: unknown key 'sed'; did you mean 'seed'?"),
    (changed("market.horizn", 8), "market.horizn: unknown key 'horizn'; did you mean 'horizon'?"),
    (
        changed("market.fares.bsae", 1.0),
        "market.fares.bsae: unknown key 'bsae'; did you mean 'base'",
    ),
    (
        changed("training.episdes", 3),
        "training.episdes: unknown key 'episdes'; did you mean 'episodes'?",
    ),
    (changed("evaluation.runs", 3), "evaluation.runs: unknown key"),
    (changed("output.folder", "x"), "output.folder: unknown key"),
    (
        changed("platforms.platform_1.lern", True),
        "platforms.platform_1.lern: unknown key 'lern'; did you mean 'learn'?",
    ),
    (
        changed("platforms.default.params.rato", 0.2),
        "platforms.default.params.rato: unknown key 'rato'; did you mean 'ratio'?",
    ),
    (
        changed("platforms.platform_1.params", {"ratio": 0.5}),
        "platforms.platform_1.params.ratio: unknown key",
    ),
    # wrong types: bool is not an int, a string is not a number
    (changed("seed", True), "seed: must be an integer, got a boolean"),
    (changed("seed", 1.5), "seed: must be an integer"),
    (changed("training.episodes", "3"), "training.episodes: must be an integer, got a string"),
    (changed("training.episodes", False), "training.episodes: must be an integer, got a boolean"),
    (changed("market.horizon", True), "market.horizon: must be an integer, got a boolean"),
    (changed("market.patience", 1.0), "market.patience: must be an integer"),
    (changed("market.fares.base", "cheap"), "market.fares.base: must be a number"),
    (
        changed("market.fares.discount_factor", True),
        "market.fares.discount_factor: must be a number, got a boolean",
    ),
    (
        changed("platforms.default.params.ratio", True),
        "platforms.default.params.ratio: must be a number, got a boolean",
    ),
    (
        changed("platforms.default.params.ratio", "0.3"),
        "platforms.default.params.ratio: must be a number",
    ),
    (
        changed("platforms.platform_1.learn", "yes"),
        "platforms.platform_1.learn: must be true or false",
    ),
    (changed("market", [1, 2]), "market: must be a mapping, got a list"),
    (changed("platforms.default", "fixed_ratio"), "platforms.default: must be a mapping"),
    (changed("name", 5), "name: must be a non-empty string"),
    ([1, 2], "must be a mapping"),
    # bad ranges
    (changed("seed", -1), "seed: must be >= 0, got -1"),
    (changed("training.episodes", -1), "training.episodes: must be >= 0, got -1"),
    (changed("training.checkpoint_every", -5), "training.checkpoint_every: must be >= 0"),
    (changed("evaluation.episodes", -2), "evaluation.episodes: must be >= 0"),
    (changed("market.patience", 0), "market.patience: must be >= 1, got 0"),
    (changed("market.horizon", 0), "market.horizon: must be >= 1, got 0"),
    (changed("market.horizon", 10_000), "market.horizon: "),
    (changed("market.fares.base", 0), "market.fares.base: must be > 0"),
    (changed("market.fares.per_distance", -0.4), "market.fares.per_distance: must be >= 0"),
    (
        changed("market.fares.discount_factor", 0.0),
        "market.fares.discount_factor: must lie in (0, 1]",
    ),
    (
        changed("market.fares.discount_factor", 1.2),
        "market.fares.discount_factor: must lie in (0, 1]",
    ),
    (
        changed("market.fares.type3_on_billing", "free"),
        "market.fares.type3_on_billing: must be one of",
    ),
    (
        changed("platforms.default.params.ratio", 1.5),
        "platforms.default.params.ratio: must lie in [0, 1], got 1.5",
    ),
    (
        changed("platforms.platform_2", {"agent": "fixed_ratio", "params": {"ratio": -0.1}}),
        "platforms.platform_2.params.ratio: must lie in [0, 1]",
    ),
    (
        changed("platforms.platform_1", {"agent": "threshold", "params": {"floor": 2}}),
        "platforms.platform_1.params.floor: must lie in [0, 1]",
    ),
    (
        changed("platforms.platform_1", {"agent": "threshold", "params": {"share": -1}}),
        "platforms.platform_1.params.share: must be >= 0",
    ),
    # agent kinds, learning, platforms, focal
    (
        changed("platforms.platform_1.agent", "alwys_accept"),
        "platforms.platform_1.agent: unknown agent kind 'alwys_accept'; did you mean",
    ),
    (changed("platforms.default", {"params": {}}), "platforms.default.agent: missing"),
    (
        changed("platforms.platform_1.learn", True),
        "platforms.platform_1.learn: 'always_accept' does not learn",
    ),
    (
        changed("platforms.platform_9", {"agent": "always_accept"}),
        "platforms.platform_9: unknown platform 'platform_9'",
    ),
    (changed("focal", "platform_7"), "focal: unknown platform 'platform_7'"),
    (changed("market.matching", "fastest"), "market.matching: "),
    (
        changed("market.profile", "bejing"),
        "market.profile: unknown built-in profile 'bejing'; did you mean 'beijing'?",
    ),
    (changed("market.profile", "missing/profile.npz"), "market.profile: profile file not found"),
    (
        changed("platforms.platform_1.checkpoint", "nowhere.pkl"),
        "platforms.platform_1.checkpoint: checkpoint not found",
    ),
]


@pytest.mark.parametrize(
    ("data", "expected"), REJECTIONS, ids=[e.split(":")[0] for _, e in REJECTIONS]
)
def test_rejection_names_the_field(data: Any, expected: str, tmp_path: Path) -> None:
    message = error_of(data, tmp_path)
    assert expected in message, message
    assert "\n" not in message


def test_unknown_kind_lists_the_known_ones() -> None:
    message = error_of(changed("platforms.default.agent", "greedy"))
    assert message.startswith("platforms.default.agent: unknown agent kind 'greedy'")
    for kind in agents.kinds():
        assert kind in message


def test_missing_platforms_without_default() -> None:
    data = valid()
    del data["platforms"]["default"]
    message = error_of(data)
    assert message.startswith("platforms: no agent for platform_2, platform_3")
    assert "'default'" in message
    data = valid()
    del data["platforms"]
    assert error_of(data).startswith("platforms: missing")


def test_learner_params_checked_against_the_real_spaces() -> None:
    checked = ("batch_size", "buffer_size", "gamma")
    learner = next(
        (
            k
            for k in agents.kinds()
            if agents.agent_class(k).learns and set(checked) & set(agents.param_names(k))
        ),
        None,
    )
    if learner is None:
        pytest.skip("no learner kind with a batch size, buffer or gamma registered")
    names = agents.param_names(learner)
    bad = next(n for n in checked if n in names)
    data = changed("platforms.platform_1", {"agent": learner, "learn": True, "params": {bad: True}})
    assert error_of(data).startswith(f"platforms.platform_1.params.{bad}: must be")
    ok = Scenario.from_dict(changed("platforms.platform_1", {"agent": learner, "learn": True}))
    assert ok.learners == ("platform_1",)


def test_defaults_fill_the_lineup_and_params() -> None:
    s = Scenario.from_dict(valid(), name="t")
    assert list(s.platforms) == [f"platform_{k}" for k in range(1, 6)]
    assert s.platforms["platform_1"].agent == "always_accept"
    assert all(s.platforms[p].params == {"ratio": 0.3} for p in list(s.platforms)[1:])
    bare = Scenario.from_dict({"platforms": {"default": {"agent": "threshold"}}}, name="bare")
    assert bare.name == "bare" and bare.seed == 0 and bare.focal == "platform_1"
    assert bare.market.horizon is None and bare.market.matching == "priority"
    assert bare.platforms["platform_3"].params == {"share": 0.5, "floor": 0.0}


def test_yaml_errors_give_the_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("name: x\nplatforms:\n  default: {agent: fixed_ratio\n  x: 1\n")
    with pytest.raises(ScenarioError, match=r"invalid YAML at line 4"):
        load_scenario(path)
    path.write_text("seed: 1\nseed: 2\n")
    with pytest.raises(ScenarioError, match=r"line 2.*duplicate key 'seed'"):
        load_scenario(path)


def test_missing_file() -> None:
    with pytest.raises(ScenarioError, match="scenario file not found"):
        load_scenario("no/such/scenario.yaml")


def test_name_defaults_to_the_file_stem(tmp_path: Path) -> None:
    data = valid()
    del data["name"]
    path = tmp_path / "my_market.yaml"
    path.write_text(yaml.safe_dump(data))
    assert load_scenario(path).name == "my_market"


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_shipped_scenarios_load_and_round_trip(path: Path, tmp_path: Path) -> None:
    scenario = load_scenario(path)
    assert scenario.focal in scenario.platforms
    copy_path = tmp_path / "config.yaml"
    copy_path.write_text(scenario.to_yaml())
    again = load_scenario(copy_path)
    assert again == scenario
    assert again.to_dict() == scenario.to_dict()


def test_shipped_scenarios_are_the_documented_lineups() -> None:
    by_name = {p.stem: load_scenario(p) for p in SCENARIOS}
    assert {"five_platforms", "baseline", "threshold"} <= set(by_name)
    five = by_name["five_platforms"].platforms
    assert five["platform_1"].agent == "pi_ddpg" and five["platform_1"].learn
    shipped = five["platform_1"].params
    assert shipped["per_cell_credit"] and shipped["actor_output"] == "linear"
    paper_preset = by_name["five_platforms_paper"].platforms["platform_1"].params
    assert paper_preset["preset"] == "paper" and not paper_preset["per_cell_credit"]
    # The two differ in the learner's choices only: same market, seed, budget, schedules.
    same = ("gamma", "noise_decay_episodes", "per_beta_steps", "refine_steps_max")
    assert all(shipped[k] == paper_preset[k] for k in same)
    assert by_name["five_platforms_paper"].market == by_name["five_platforms"].market
    assert by_name["ddpg"].platforms["platform_1"].agent == "ddpg"
    paper = by_name["paper_training"]
    assert paper.training.episodes == 1000 and paper.platforms["platform_1"].learn
    assert all(
        five[p].agent == "fixed_ratio" and five[p].params["ratio"] == 0.3 for p in list(five)[1:]
    )
    assert all(c.params == {"ratio": 0.3} for c in by_name["baseline"].platforms.values())
    assert by_name["threshold"].platforms["platform_1"].agent == "threshold"


def test_relative_paths_resolve_against_the_yaml_folder(tmp_path: Path) -> None:
    folder = tmp_path / "study"
    folder.mkdir()
    profiles.save(profiles.beijing(), folder / "city.npz")
    agent = agents.make(
        "fixed_ratio",
        make_env(Scenario.from_dict(valid())).observation_space("platform_1"),
        make_env(Scenario.from_dict(valid())).action_space("platform_1"),
        ratio=0.6,
    )
    agent.save(folder / "p2.pkl")
    data = changed("market.profile", "city.npz")
    data["platforms"]["platform_2"] = {"agent": "fixed_ratio", "checkpoint": "p2.pkl"}
    path = folder / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    scenario = load_scenario(path)
    assert scenario.market.profile == str((folder / "city.npz").resolve())
    assert scenario.platforms["platform_2"].checkpoint == str((folder / "p2.pkl").resolve())
    # Written absolute, the resolved scenario loads from anywhere.
    elsewhere = tmp_path / "config.yaml"
    elsewhere.write_text(scenario.to_yaml())
    assert load_scenario(elsewhere) == scenario
    env = make_env(scenario)
    restored = build_agent(env, "platform_2", scenario.platforms["platform_2"], seed=0)
    assert restored.params["ratio"] == 0.6


def test_checkpoint_of_another_kind_is_refused(tmp_path: Path) -> None:
    env = make_env(Scenario.from_dict(valid()))
    agents.make(
        "always_accept", env.observation_space("platform_1"), env.action_space("platform_1")
    ).save(tmp_path / "a.pkl")
    with pytest.raises(ScenarioError) as caught:  # checked at load: kind, shapes, integrity
        Scenario.from_dict(
            changed("platforms.platform_2", {"agent": "fixed_ratio", "checkpoint": "a.pkl"}),
            base_dir=tmp_path,
        )
    assert caught.value.field == "platforms.platform_2.checkpoint"
    assert "holds a 'always_accept' agent, expected 'fixed_ratio'" in caught.value.problem


def test_make_env_follows_the_market_and_overrides(tmp_path: Path) -> None:
    data = changed("market.fares", {"discount_factor": 0.5})
    scenario = Scenario.from_dict(data)
    env = make_env(scenario)
    assert env.horizon == 8
    assert env.possible_agents == list(scenario.platforms)
    assert make_env(scenario, horizon=4).horizon == 4
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    assert make_env(path).horizon == 8
    fares = scenario.market.fares
    assert fares.discount_factor == 0.5 and fares.base is None


def test_seeds_are_derived_and_distinct() -> None:
    assert episode_seed(0, 0) == episode_seed(0, 0)
    assert len({episode_seed(0, e) for e in range(50)}) == 50
    assert episode_seed(0, 1) != episode_seed(1, 1)
    assert len({agent_seed(0, k) for k in range(5)} | {episode_seed(0, e) for e in range(5)}) == 10


def test_a_learner_preset_resolves_to_its_values_and_keeps_its_name() -> None:
    entry = {"agent": "pi_ddpg", "learn": True, "params": {"preset": "paper", "gamma": 0.5}}
    s = Scenario.from_dict(changed("platforms.platform_1", entry), name="t")
    params = s.platforms["platform_1"].params
    assert params["preset"] == "paper" and params["gamma"] == 0.5
    for name, value in agents.presets("pi_ddpg")["paper"].items():
        assert params[name] == value, name
    entry["params"]["preset"] = "papr"
    message = error_of(changed("platforms.platform_1", entry))
    assert message.startswith("platforms.platform_1.params.preset: unknown preset 'papr'")
    assert "did you mean 'paper'" in message


@pytest.mark.parametrize(
    "text, seeds",
    [("0-4", [0, 1, 2, 3, 4]), ("0,3,7", [0, 3, 7]), ("0-2,9", [0, 1, 2, 9]), ("5", [5])],
)
def test_seed_lists_read_ranges_and_lists(text: str, seeds: list[int]) -> None:
    from marketsim.schema import parse_seeds

    assert parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["", "a", "3-1", "-1", "0,0", "0-2,1"])
def test_bad_seed_lists_are_value_errors(text: str) -> None:
    from marketsim.schema import parse_seeds

    with pytest.raises(ValueError, match="seed"):
        parse_seeds(text)


def test_a_float_in_exponent_form_is_a_number_and_settings_apply_before_validation(
    tmp_path: Path,
) -> None:
    """``1e-4`` is a float (YAML 1.2; PyYAML alone reads it as text), and ``load_scenario``'s
    settings change the data before the models check it."""
    path = tmp_path / "s.yaml"
    path.write_text(
        "market: {horizon: 4}\n"
        "platforms:\n"
        "  platform_1: {agent: ddpg, learn: true, params: {actor_lr: 1e-4, critic_lr: 2E-3}}\n"
        "  default: {agent: fixed_ratio}\n"
    )
    params = load_scenario(path).platforms["platform_1"].params
    assert params["actor_lr"] == 1e-4 and params["critic_lr"] == 2e-3
    changed_lr = load_scenario(path, ["platforms.platform_1.params.actor_lr=3e-5"])
    assert changed_lr.platforms["platform_1"].params["actor_lr"] == 3e-5
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path, ["platforms.platform_1.params.actor_lr=fast"])
    assert caught.value.field == "platforms.platform_1.params.actor_lr"


# --------------------------------------------------------------------------- with_


@pytest.mark.parametrize(
    ("changes", "path", "words"),
    [
        ({"training.episodes": -1}, "training.episodes", "must be >= 0, got -1"),
        ({"training.episodes": True}, "training.episodes", "must be an integer, got a boolean"),
        ({"training.episodez": 3}, "training.episodez", "did you mean 'episodes'"),
        ({"seed": -2}, "seed", "must be >= 0, got -2"),
        ({"evaluation.episodes": "5"}, "evaluation.episodes", "must be an integer"),
        ({"platforms.platform_2.params.ratio": 1.5}, "platforms.platform_2.params.ratio", "[0, 1]"),
        ({"platforms.platform_9": {"agent": "always_accept"}}, "platforms.platform_9", "unknown"),
        ({"focal": "platform_9"}, "focal", "unknown platform 'platform_9'"),
        ({"seed.value": 1}, "seed", "is not a section"),
    ],
)
def test_a_bad_change_is_refused_with_its_path(changes: dict, path: str, words: str) -> None:
    scenario = Scenario.from_dict(valid())
    with pytest.raises(ScenarioError) as caught:
        scenario.with_(changes)
    assert caught.value.field == path
    assert words in str(caught.value) and "\n" not in str(caught.value)
    assert str(caught.value).startswith(f"{path}: ")


def test_a_change_equals_the_file_edited_by_hand(tmp_path: Path) -> None:
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(valid()))
    scenario = load_scenario(path)
    changes = {
        "training.episodes": 7,
        "platforms.platform_2.params.ratio": 0.8,
        "platforms.platform_3": {"agent": "threshold"},
        "evaluation.episodes": 0,
    }
    edited = copy.deepcopy(valid())
    edited["training"]["episodes"] = 7
    edited["platforms"]["platform_2"] = {"agent": "fixed_ratio", "params": {"ratio": 0.8}}
    edited["platforms"]["platform_3"] = {"agent": "threshold"}
    edited["evaluation"]["episodes"] = 0
    path.write_text(yaml.safe_dump(edited))
    by_hand = load_scenario(path)
    changed_copy = scenario.with_(changes, seed=4)
    assert changed_copy != by_hand  # the seed differs
    assert changed_copy == by_hand.with_(seed=4)
    assert changed_copy.with_(seed=0) == by_hand
    assert changed_copy.source == path
    # The original is left as it is, and no change is the scenario itself.
    assert (
        scenario.training.episodes == 2 and scenario.platforms["platform_2"].params["ratio"] == 0.3
    )
    assert scenario.with_() is scenario


def test_a_change_is_validated_as_the_file_is_against_the_market(tmp_path: Path) -> None:
    """What only the market can show (the spaces an agent is built on, the profile's day) is
    checked too: ``with_`` validates the whole scenario again, not the one field."""
    scenario = Scenario.from_dict(valid())
    with pytest.raises(ScenarioError) as caught:
        scenario.with_({"market.horizon": 97})
    assert caught.value.field == "market.horizon" and "the profile's day" in str(caught.value)
    assert scenario.with_({"market.horizon": 96}).market.horizon == 96
