"""`rlcourse reproduce comparison-table-1`: the shipped agents tested over 100 greedy episodes
beside Table 1 of the DQN/A3C/DDPG comparison report."""

import json
import shutil

import numpy as np
import pytest

from rlcourse.cli import main
from rlcourse.reproduce import REPRODUCTIONS, comparison, run_reproduction
from rlcourse.reproduce.comparison import (
    ENVIRONMENTS,
    PAPER_TABLE_1,
    TASKS,
    format_table,
    shipped_run,
    table_1,
)

SHIPPED = comparison.AGENTS_DIR
CELL_KEYS = {"mean", "max", "std", "episodes"}


@pytest.fixture
def agents_dir(tmp_path, monkeypatch):
    """An empty agents folder in place of notebooks/agents; tests copy shipped agents in."""
    folder = tmp_path / "agents"
    folder.mkdir()
    monkeypatch.setattr(comparison, "AGENTS_DIR", folder)
    return folder


def ship(agents_dir, name, as_name=None):
    shutil.copytree(SHIPPED / name, agents_dir / (as_name or name))


def test_paper_constant_holds_the_reports_table_1():
    assert PAPER_TABLE_1["dqn"]["lunar-lander"] == {"mean": 51.57, "max": 81.61, "std": 13.29}
    assert PAPER_TABLE_1["a3c"]["flappy-bird"] == {"mean": 109.78, "max": 264.0, "std": 87.46}
    assert PAPER_TABLE_1["a3c"]["bipedal-walker"]["max"] == 318.45
    assert PAPER_TABLE_1["dqn"]["bipedal-walker-hardcore"]["std"] == 104.74
    assert PAPER_TABLE_1["ddpg"]["bipedal-walker-hardcore"] == {"mean": -25.61, "max": 6.57,
                                                                  "std": 31.30}
    assert "flappy-bird" not in PAPER_TABLE_1["ddpg"]
    assert all(set(PAPER_TABLE_1[a]) == set(TASKS) for a in ("dqn", "a3c"))


def test_environments_and_run_directories():
    assert ENVIRONMENTS["dqn"]["flappy-bird"] == "rlcourse/FlappyBirdPixels-v0"
    assert ENVIRONMENTS["a3c"]["flappy-bird"] == "rlcourse/FlappyBirdVector-v0"
    assert ENVIRONMENTS["ddpg"]["lunar-lander"] == "LunarLanderContinuous-v3"
    assert ENVIRONMENTS["td3"] == ENVIRONMENTS["ddpg"]
    assert shipped_run("dqn", "flappy-bird") == SHIPPED / "dqn-FlappyBirdPixels-v0"
    assert shipped_run("a3c", "bipedal-walker").name == "a3c-BipedalWalkerDiscrete-v0"
    reproduction = REPRODUCTIONS["comparison-table-1"]
    assert reproduction.formatter == "format_table"
    assert SHIPPED / "dqn-LunarLander-v3" in reproduction.agent_dirs()


def test_cli_json_with_shipped_agents_in_quick_mode(agents_dir, capsys):
    ship(agents_dir, "dqn-LunarLander-v3")
    ship(agents_dir, "a3c-LunarLander-v3")
    assert main(["reproduce", "comparison-table-1", "--quick", "--json"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert set(table) == {"dqn", "a3c", "ddpg", "td3", "paper"}
    assert set(table["dqn"]) == set(TASKS) and "flappy-bird" not in table["ddpg"]
    for algo in ("dqn", "a3c"):
        cell = table[algo]["lunar-lander"]
        assert set(cell) == CELL_KEYS and cell["episodes"] == 5
        assert cell["max"] >= cell["mean"] > PAPER_TABLE_1[algo]["lunar-lander"]["mean"]
    assert table["dqn"]["flappy-bird"] is None and table["ddpg"]["lunar-lander"] is None
    assert table["paper"]["ddpg"]["bipedal-walker"] == {"mean": -19.34, "max": 3.83,
                                                        "std": 40.83, "episodes": 100}
    assert "flappy-bird" not in table["paper"]["ddpg"] and "td3" not in table["paper"]


def test_missing_agents_are_null_and_written_as_not_trained_yet(agents_dir, tmp_path):
    table = run_reproduction("comparison-table-1", quick=True, out_dir=tmp_path / "out")
    assert all(cell is None for algo in ENVIRONMENTS for cell in table[algo].values())
    text = (tmp_path / "out" / "table_1.md").read_text()
    assert text == format_table(table)
    assert "not trained yet (paper 51.57)" in text and "not trained yet (paper 72.13)" in text
    assert "Cells beating the report's mean: none yet." in text


def test_full_mode_tests_100_seeded_episodes_and_counts_flappy_bird_pipes(agents_dir,
                                                                         monkeypatch):
    from rlcourse.evaluation import EvaluationResult

    ship(agents_dir, "dqn-FlappyBirdPixels-v0")
    ship(agents_dir, "dqn-LunarLander-v3")
    calls = []

    def fake_evaluate(act, env_id, episodes, seed, env_kwargs=None, info_key=None):
        calls.append((env_id, episodes, seed, info_key))
        returns = tuple(float(i) for i in range(episodes))  # returns 0..99, pipes 10..109
        info = tuple(r + 10 for r in returns) if info_key else ()
        return EvaluationResult(float(np.mean(returns)), float(np.std(returns)), 0.0,
                                float(episodes - 1), episodes, returns, info)

    monkeypatch.setattr("rlcourse.evaluation.evaluate", fake_evaluate)
    table = table_1()
    assert sorted(calls) == [("LunarLander-v3", 100, 10_000, None),
                             ("rlcourse/FlappyBirdPixels-v0", 100, 10_000, "score")]
    assert table["dqn"]["flappy-bird"] == {"mean": 59.5, "max": 109.0,
                                           "std": pytest.approx(np.std(range(100))),
                                           "episodes": 100}
    assert table["dqn"]["lunar-lander"]["max"] == 99.0


def test_flappy_bird_reports_its_pipes_under_the_key_the_table_reads():
    from rlcourse.evaluation import evaluate

    def never_flap(obs):
        return np.zeros(len(obs), dtype=np.int64)

    result = evaluate(never_flap, "rlcourse/FlappyBirdVector-v0", 2, 10_000,
                      info_key=comparison.SCORE_INFO_KEYS["flappy-bird"])
    assert result.info == (0.0, 0.0)


def test_a_run_directory_of_another_algorithm_or_env_is_a_clear_error(agents_dir, capsys):
    ship(agents_dir, "dqn-LunarLander-v3", as_name="a3c-LunarLander-v3")
    with pytest.raises(ValueError, match=r"a3c-LunarLander-v3 should hold an agent trained by "
                                         r"a3c on LunarLander-v3.*written by 'dqn'"):
        table_1(quick=True)
    assert main(["reproduce", "comparison-table-1", "--quick"]) == 1
    assert "should hold an agent trained by a3c" in capsys.readouterr().err
    shutil.rmtree(agents_dir / "a3c-LunarLander-v3")
    ship(agents_dir, "dqn-LunarLander-v3", as_name="dqn-FlappyBirdPixels-v0")
    with pytest.raises(ValueError, match="on 'LunarLander-v3'"):
        table_1(quick=True)


def test_formatter_puts_ours_beside_the_paper_and_names_the_beaten_cells():
    table = {algo: {task: None for task in row} for algo, row in ENVIRONMENTS.items()}
    table["paper"] = {a: {t: {**c, "episodes": 100} for t, c in row.items()}
                      for a, row in PAPER_TABLE_1.items()}
    table["dqn"]["lunar-lander"] = {"mean": 260.15, "max": 303.7, "std": 48.46, "episodes": 100}
    table["a3c"]["flappy-bird"] = {"mean": 50.0, "max": 120.0, "std": 30.0, "episodes": 100}
    table["td3"]["bipedal-walker"] = {"mean": 300.0, "max": 310.0, "std": 5.0, "episodes": 100}
    text = format_table(table)
    lines = text.splitlines()
    assert lines[0] == ("| agent | Flappy Bird | LunarLander | BipedalWalker | "
                        "BipedalWalkerHardcore |")
    dqn = next(line for line in lines if line.startswith("| DQN |"))
    assert "260.15 +- 48.46 (max 303.70); paper 51.57 **beaten**" in dqn
    assert "not trained yet (paper 109.54)" in dqn
    a3c = next(line for line in lines if line.startswith("| A3C |"))
    assert "50.00 +- 30.00 (max 120.00); paper 109.78 |" in a3c  # below the paper: no mark
    assert "| DDPG | n/a | not trained yet (paper -71.41) |" in text
    assert "| TD3 (not in the report) | n/a |" in text
    assert "paper DDPG -19.34 **beaten**" in text
    assert ("Cells beating the report's mean: DQN LunarLander, TD3 BipedalWalker (against "
            "DDPG).") in text


def test_the_shipped_agents_and_measurements_stay_under_40_mb():
    """Issue 14's limit on notebooks/agents/, every file git keeps counted (decimal megabytes;
    a run in progress keeps its replay memory beside it, which git ignores)."""
    import subprocess

    from rlcourse.reproduce import AGENTS_DIR

    ignored = set(subprocess.run(
        ["git", "ls-files", "--others", "--ignored", "--exclude-standard", "."],
        cwd=AGENTS_DIR, capture_output=True, text=True, check=False).stdout.split())
    sizes = {path: path.stat().st_size for path in AGENTS_DIR.rglob("*")
             if path.is_file() and str(path.relative_to(AGENTS_DIR)) not in ignored}
    # Runs still training across sessions (training/: their resumable state, a few MB each)
    # are not shipped agents; they have a budget of their own.
    training = {path: size for path, size in sizes.items()
                if path.relative_to(AGENTS_DIR).parts[0] == "training"}
    assert sum(training.values()) < 10_000_000, sorted(training)
    sizes = {path: size for path, size in sizes.items() if path not in training}
    largest = sorted(sizes, key=sizes.get)[-3:]
    assert sum(sizes.values()) < 40_000_000, (
        f"notebooks/agents holds {sum(sizes.values()):,} bytes; the largest files: "
        + ", ".join(f"{path.relative_to(AGENTS_DIR)} ({sizes[path]:,})" for path in largest))
