"""The tuned settings in rlcourse/hyperparameters/ are each algorithm's DEFAULTS, every entry is
a valid configuration, and every run directory an entry names was made by its command."""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import shlex
from pathlib import Path

import pytest

import rlcourse  # noqa: F401  (registers the course's environments)
from rlcourse.algos.registry import ALGORITHMS, build_config, get_algorithm, parse_overrides
from rlcourse.hyperparameters import MODULES, Tuned, defaults, tuned

ROOT = Path(__file__).resolve().parents[1]

ENTRIES = [(algo, env_id, entry) for algo in MODULES for env_id, entry in tuned(algo).items()]
IDS = [f"{algo}:{env_id}" for algo, env_id, _ in ENTRIES]
WITH_AGENT = [(algo, env_id, entry) for algo, env_id, entry in ENTRIES if entry.agent]

# Settings that came into an entry after its run directory was trained, so that its config.json
# lacks them: CartPole's DQN agent predates stop_return (which ends a run at the first
# evaluation of 500 and returns the same network sooner).
ADDED_AFTER_THE_RUN = {("dqn", "CartPole-v1"): {"stop_return"}}

# A curriculum's earlier stages shipped without their network, for the 40 MB budget (config.json,
# logs and curve stay; the entry's notes say so, and retraining the table makes them): the
# pixel DQN's first stage and the racetrack PPO's first two.
SHIPPED_WITHOUT_NETWORK = {"notebooks/agents/dqn-FlappyBirdPixels-v0-stage1",
                           "notebooks/agents/ppo-LapRacetrack-v0-stage1",
                           "notebooks/agents/ppo-LapRacetrack-v0-stage2"}


def _command_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rlcourse", add_help=False)
    parser.add_argument("program")
    parser.add_argument("command")
    parser.add_argument("algo")
    parser.add_argument("--env", required=True)
    parser.add_argument("--seed", type=int)
    parser.add_argument("--total-steps", type=int)
    parser.add_argument("--workers", type=int)
    parser.add_argument("--out")
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--no-progress", action="store_true")
    return parser


def command_overrides(command: str) -> tuple[str, str, dict]:
    """``(algo, env_id, overrides)`` of a ``rlcourse train`` command, as the CLI builds them."""
    args = _command_parser().parse_args(shlex.split(command))
    assert (args.program, args.command) == ("rlcourse", "train"), command
    overrides = parse_overrides(get_algorithm(args.algo).config_type(), args.set)
    for option in ("seed", "total_steps", "workers"):
        if getattr(args, option) is not None:
            overrides[option] = getattr(args, option)
    return args.algo, args.env, overrides


def test_one_module_per_algorithm_and_defaults_are_its_settings():
    assert set(MODULES) == set(ALGORITHMS)
    for algo, algorithm in ALGORITHMS.items():
        module_defaults = algorithm.load().DEFAULTS
        assert module_defaults == defaults(algo)
        assert module_defaults == {env_id: entry.settings
                                   for env_id, entry in tuned(algo).items()}
    # copies: changing what defaults() returns changes no entry
    copy = defaults("dqn")
    copy["CartPole-v1"]["hidden_sizes"].append(1)
    assert tuned("dqn")["CartPole-v1"].settings["hidden_sizes"] == [256, 256]
    with pytest.raises(ValueError, match="unknown algorithm"):
        tuned("sarsa")


@pytest.mark.parametrize("algo, env_id, entry", ENTRIES, ids=IDS)
def test_entry_is_a_valid_configuration(algo, env_id, entry):
    assert isinstance(entry, Tuned)
    algorithm = get_algorithm(algo)
    config = build_config(algorithm, env_id, dict(entry.settings))  # validates
    assert {key: getattr(config, key) for key in entry.settings} == entry.settings
    init_from = entry.settings.get("init_from")
    if init_from:
        assert (ROOT / init_from / "model.pt").is_file(), init_from


@pytest.mark.parametrize("algo, env_id, entry", ENTRIES, ids=IDS)
def test_entry_has_a_command_a_result_and_notes_for_its_algorithm(algo, env_id, entry):
    assert entry.command.strip() and entry.result.strip()
    command_algo, command_env, _ = command_overrides(entry.command)
    assert (command_algo, command_env) == (algo, env_id)


@pytest.mark.parametrize("algo, env_id, entry", WITH_AGENT,
                         ids=[f"{a}:{e}" for a, e, _ in WITH_AGENT])
def test_agent_was_made_by_the_command_with_these_settings(algo, env_id, entry):
    run = ROOT / entry.agent
    assert (run / "config.json").is_file(), entry.agent
    assert (run / "model.pt").is_file() != (entry.agent in SHIPPED_WITHOUT_NETWORK), entry.agent
    stored = json.loads((run / "config.json").read_text())
    assert stored["command"] == entry.command
    assert (stored["algo"], stored["env_id"]) == (algo, env_id)
    _, _, overrides = command_overrides(entry.command)
    algorithm = get_algorithm(algo)
    rebuilt = dataclasses.asdict(build_config(algorithm, env_id, overrides))
    absent = set(rebuilt) - set(stored["config"])
    # Every setting the run recorded is what the command gives with today's defaults...
    assert {key: rebuilt[key] for key in stored["config"]} == stored["config"]
    # ...and a setting it predates is either the dataclass default or named above.
    field_defaults = {f.name: f.default for f in dataclasses.fields(algorithm.config_type())}
    changed = {key for key in absent if rebuilt[key] != field_defaults[key]}
    assert changed == ADDED_AFTER_THE_RUN.get((algo, env_id), set())
    # The entry's settings, where the command does not override them, are the run's.
    for key, value in entry.settings.items():
        if key in absent:
            continue
        assert stored["config"][key] == overrides.get(key, value), key


def test_every_shipped_agent_has_an_entry_or_is_a_later_stage():
    named = {entry.agent for _, _, entry in WITH_AGENT}
    agents = {f"notebooks/agents/{path.parent.name}"
              for path in (ROOT / "notebooks" / "agents").glob("*/config.json")}
    # A curriculum's later stages (the pixel DQN's second, the racetrack PPO's second and third)
    # are the first stage's entry with --set overrides, each named in that entry's notes.
    later_stages = {
        "notebooks/agents/dqn-FlappyBirdPixels-v0": ("dqn", "rlcourse/FlappyBirdPixels-v0"),
        "notebooks/agents/ppo-LapRacetrack-v0": ("ppo", "rlcourse/LapRacetrack-v0"),
        "notebooks/agents/ppo-LapRacetrack-v0-stage2": ("ppo", "rlcourse/LapRacetrack-v0"),
    }
    assert agents - named == set(later_stages)
    assert {agent for agent in agents
            if not (ROOT / agent / "model.pt").is_file()} == SHIPPED_WITHOUT_NETWORK
    for agent, (algo, env_id) in later_stages.items():
        # named as itself, not only as the prefix of another stage's folder
        assert re.search(re.escape(agent) + r"(?![\w-])", tuned(algo)[env_id].notes), agent
