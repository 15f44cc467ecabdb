"""`rlcourse reproduce racetrack-table-iv`: the shipped racetrack agents tested with 0, 3 and 8
other vehicles, beside the paper's Table IV."""

import importlib
import json

import pytest

from rlcourse.cli import main
from rlcourse.reproduce.racetrack import (
    ENV_ID,
    PAPER_TABLE_IV,
    format_table,
    shipped_run,
    table_iv,
)


def test_table_iv_holds_the_papers_rows():
    assert PAPER_TABLE_IV["ppo"] == {"0": 152.0, "3": 126.0, "8": 72.0}
    assert PAPER_TABLE_IV["ddpg"] == {"0": 142.0, "3": 38.0, "8": 38.0}
    assert PAPER_TABLE_IV["a3c"] == {"0": 92.0, "3": 92.0, "8": 29.0}


def test_json_maps_each_algorithm_to_its_three_columns(capsys):
    assert main(["reproduce", "racetrack-table-iv", "--quick", "--json"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert table["paper"] == PAPER_TABLE_IV
    assert set(table["ppo"]) == {"0", "3", "8"}
    for cell in table["ppo"].values():
        assert set(cell) == {"mean", "std", "episodes", "ci95"} and cell["episodes"] == 4
    text = format_table(table)
    for algo, paper in PAPER_TABLE_IV.items():  # a row of numbers for every shipped agent
        shipped = (shipped_run(algo) / "model.pt").exists()
        assert (algo in table) == shipped
        empty_row = f"| {algo.upper()} | - (paper {paper['0']:.0f})"
        assert (empty_row in text) != shipped and f"(paper {paper['8']:.0f})" in text
    assert {"ppo", "ddpg", "a3c"} <= set(table)
    # With traffic, where an agent's lead over the paper is several standard errors of 4
    # episodes, it stays ahead here too (seeds 10000-10003: DDPG 105.3 and 136.5 against 38,
    # A3C 69.0 against 29; over 100 episodes 141.9, 105.0 and 69.4).
    for algo, vehicles in (("ddpg", "3"), ("ddpg", "8"), ("a3c", "8")):
        assert table[algo][vehicles]["mean"] > PAPER_TABLE_IV[algo][vehicles], (algo, vehicles)


def test_table_iv_tests_every_shipped_agent_on_the_three_traffic_settings(monkeypatch):
    calls = []

    def fake_evaluate(act, env_id, episodes, seed, env_kwargs=None, info_key=None):
        from rlcourse.evaluation import EvaluationResult

        calls.append((env_id, episodes, seed, env_kwargs["other_vehicles"]))
        return EvaluationResult(1.0, 0.0, 1.0, 1.0, episodes, (1.0,) * episodes)

    monkeypatch.setattr("rlcourse.evaluation.evaluate", fake_evaluate)
    table = table_iv(quick=False)
    assert [c[3] for c in calls if c[0] == "rlcourse/LapRacetrack-v0"][:3] == [0, 3, 8]
    assert all(c[1] == 100 and c[2] == 10_000 for c in calls)
    assert table["ppo"]["8"] == {"mean": 1.0, "std": 0.0, "episodes": 100,
                                 "ci95": [1.0, 1.0]}


def test_each_cell_has_the_bootstrap_interval_of_its_mean():
    import numpy as np

    from rlcourse.reproduce.racetrack import mean_ci95

    returns = np.random.default_rng(0).normal(100.0, 40.0, size=100)
    low, high = mean_ci95(returns)
    half_width = 1.96 * returns.std() / np.sqrt(len(returns))
    assert low < returns.mean() < high and mean_ci95(returns) == [low, high]
    assert (high - low) / 2 == pytest.approx(half_width, rel=0.15)


@pytest.mark.parametrize("algo", ["ppo", "ddpg", "a3c"])
def test_shipped_racetrack_agents_drive_the_empty_track_better_than_the_paper(algo):
    from rlcourse.algos.registry import act_fn_from_checkpoint
    from rlcourse.checkpoints import load_checkpoint
    from rlcourse.evaluation import evaluate
    from rlcourse.reproduce.retrain import earlier_stages

    defaults = importlib.import_module(f"rlcourse.algos.{algo}").DEFAULTS[ENV_ID]
    run_dir = shipped_run(algo)
    # The plain `rlcourse train ALGO --env ENV_ID` repeats the agent's first stage (the agent
    # itself where it has no earlier one); every stage trained on the racetrack.
    stages = [*earlier_stages(run_dir), run_dir]
    first = json.loads((stages[0] / "config.json").read_text())
    assert first["config"] == {**first["config"], **defaults}
    for stage in stages:
        config = json.loads((stage / "config.json").read_text())
        assert config["algo"] == algo and config["config"]["env_id"] == ENV_ID
    act = act_fn_from_checkpoint(load_checkpoint(run_dir / "model.pt"), ENV_ID)
    # With no other vehicles the episode is the same for every seed (100 episodes: PPO 152.2,
    # DDPG 156.6, A3C 159.6; the paper's 152, 142 and 92).
    score = evaluate(act, ENV_ID, 2, 10_000, env_kwargs={"other_vehicles": 0})
    assert score.mean > PAPER_TABLE_IV[algo]["0"], score
