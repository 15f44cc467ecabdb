"""`rlcourse reproduce comparison-table-1`: the shipped agents tested over 100 greedy episodes
beside Table 1 of the DQN/A3C/DDPG comparison report."""

import json
import shutil

import numpy as np
import pytest

from rlcourse.cli import main
from rlcourse.evaluation import evaluate
from rlcourse.reproduce import REPRODUCTIONS, comparison, run_reproduction
from rlcourse.reproduce.comparison import (
    ENVIRONMENTS,
    PAPER_TABLE_1,
    REPORT_ENVIRONMENTS,
    TASKS,
    cell_verdicts,
    format_table,
    load_agent,
    shipped_run,
    table_1,
)
from rlcourse.seed_ranges import TEST_SEED

SHIPPED = comparison.AGENTS_DIR
CELL_KEYS = {"mean", "max", "std", "episodes", "env_id", "se", "ci95"}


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
    assert ENVIRONMENTS["a3c"]["flappy-bird"] == "rlcourse/FlappyBirdPixels-v0"
    assert shipped_run("a3c", "flappy-bird") == SHIPPED / "a3c-FlappyBirdPixels-v0"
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
        assert cell["env_id"] == "LunarLander-v3"
        assert cell["ci95"] == pytest.approx([cell["mean"] - 1.96 * cell["std"] / 2,
                                              cell["mean"] + 1.96 * cell["std"] / 2], rel=1e-3)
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
    assert "Beaten: 0 of the report's 11 cells" in text
    assert "DQN LunarLander not trained yet" in text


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
    se = np.std(range(100), ddof=1) / 10
    assert table["dqn"]["flappy-bird"] == {"mean": 59.5, "max": 109.0,
                                           "std": pytest.approx(np.std(range(100))),
                                           "episodes": 100,
                                           "env_id": "rlcourse/FlappyBirdPixels-v0",
                                           "se": pytest.approx(se),
                                           "ci95": pytest.approx([59.5 - 1.959964 * se,
                                                                  59.5 + 1.959964 * se])}
    assert table["dqn"]["lunar-lander"]["max"] == 99.0


@pytest.mark.parametrize("algo", ["dqn", "a3c"])
def test_the_pixel_agents_fly_the_first_2000_frames_of_a_test_episode(algo):
    """The pixel agents pass 52 (DQN) and 50 (A3C) pipes in the first 2,000 frames of test
    episode 0 (about 43 frames a pipe; the whole episode, to the 10,000-frame cap, takes a
    minute and a half from pixels). The pixel DQN's first stage crashed there after 12; a
    policy that never flaps passes none."""
    from rlcourse.hyperparameters import defaults
    from rlcourse.runs import read_config

    run_dir = shipped_run(algo, "flappy-bird")
    config = read_config(run_dir)
    assert (config["algo"], config["env_id"]) == (algo, "rlcourse/FlappyBirdPixels-v0")
    if algo == "a3c":  # the DQN's is a second stage, from its first (tests/test_dqn.py)
        assert config["config"] == {**config["config"],
                                    **defaults(algo)["rlcourse/FlappyBirdPixels-v0"]}
    act = load_agent(algo, "flappy-bird")
    result = evaluate(act, "rlcourse/FlappyBirdPixels-v0", 1, TEST_SEED,
                      env_kwargs={"max_episode_steps": 2_000}, info_key="score")
    assert result.info[0] >= 45, result


def test_flappy_bird_reports_its_pipes_under_the_key_the_table_reads():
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


def empty_table():
    table = {algo: {task: None for task in row} for algo, row in ENVIRONMENTS.items()}
    table["paper"] = {a: {t: {**c, "episodes": 100} for t, c in row.items()}
                      for a, row in PAPER_TABLE_1.items()}
    return table


def test_formatter_puts_ours_beside_the_paper_and_names_the_beaten_cells():
    table = empty_table()
    table["dqn"]["lunar-lander"] = {"mean": 260.15, "max": 303.7, "std": 48.46, "episodes": 100}
    table["a3c"]["flappy-bird"] = {"mean": 150.0, "max": 220.0, "std": 30.0, "episodes": 100,
                                   "env_id": "rlcourse/FlappyBirdVector-v0"}
    table["a3c"]["lunar-lander"] = {"mean": -30.0, "max": 20.0, "std": 10.0, "episodes": 100}
    table["td3"]["bipedal-walker"] = {"mean": 300.0, "max": 310.0, "std": 5.0, "episodes": 100}
    text = format_table(table)
    lines = text.splitlines()
    assert lines[0] == ("| agent | Flappy Bird | LunarLander | BipedalWalker | "
                        "BipedalWalkerHardcore |")
    dqn = next(line for line in lines if line.startswith("| DQN |"))
    assert "260.15 +- 48.46 (max 303.70); paper 51.57 **beaten**" in dqn
    assert "not trained yet (paper 109.54)" in dqn
    a3c = next(line for line in lines if line.startswith("| A3C |"))
    # above the report's 109.78, but from the features where the report played from pixels
    assert ("150.00 +- 30.00 (max 220.00); paper 109.78 from pixels (4 stacked 84 x 84 frames), "
            "ours from the game's 12 features |") in a3c
    assert "-30.00 +- 10.00 (max 20.00); paper -18.23 |" in a3c  # below the paper: no mark
    assert "| DDPG | n/a | not trained yet (paper -71.41) |" in text
    assert "| TD3 (not in the report) | n/a | not trained yet | 300.00 +- 5.00 (max 310.00) |" \
        in text
    assert "**beaten**" not in next(line for line in lines if line.startswith("| TD3"))
    summary = lines[-1]
    assert summary.startswith("Beaten: 1 of the report's 11 cells")
    se = 48.46 / np.sqrt(99)
    assert (f"DQN LunarLander 260.15 [{260.15 - 1.96 * se:.2f}, {260.15 + 1.96 * se:.2f}] "
            "against 51.57") in summary
    assert "A3C Flappy Bird 150.00 [" in summary and "a different row, not counted" in summary
    assert "TD3 is not in the report: its row is ours alone and beats no cell." in summary


def test_a_cell_counts_only_for_the_same_algorithm_on_the_same_input():
    assert REPORT_ENVIRONMENTS["a3c"]["flappy-bird"] == "rlcourse/FlappyBirdPixels-v0"
    assert REPORT_ENVIRONMENTS["dqn"] == ENVIRONMENTS["dqn"]
    assert "td3" not in REPORT_ENVIRONMENTS
    table = empty_table()
    for algo, row in ENVIRONMENTS.items():  # every cell of ours far above every report mean
        for task in row:
            table[algo][task] = {"mean": 1_000.0, "max": 1_000.0, "std": 1.0, "episodes": 100}
    verdicts = cell_verdicts(table)
    assert len(verdicts) == 11 and all(v["algo"] != "td3" for v in verdicts)
    assert sum(v["beaten"] for v in verdicts) == 11
    # an A3C agent tested on the game's features (the cell records its environment) does not
    table["a3c"]["flappy-bird"]["env_id"] = "rlcourse/FlappyBirdVector-v0"
    verdicts = cell_verdicts(table)
    assert sum(v["beaten"] for v in verdicts) == 10
    a3c_flappy = next(v for v in verdicts if (v["algo"], v["task"]) == ("a3c", "flappy-bird"))
    assert a3c_flappy["status"] == "different input" and not a3c_flappy["beaten"]


def test_a_cell_beaten_by_less_than_one_standard_error_is_said_so():
    table = empty_table()
    # A3C BipedalWalker as stored: 194.70 +- 136.19 against 185.33; se = 136.19 / sqrt(99)
    table["a3c"]["bipedal-walker"] = {"mean": 194.70, "max": 319.68, "std": 136.19,
                                      "episodes": 100}
    table["dqn"]["bipedal-walker"] = {"mean": 277.65, "max": 300.97, "std": 71.62,
                                      "episodes": 100}
    table["dqn"]["bipedal-walker-hardcore"] = {"mean": 14.84, "max": 296.63, "std": 115.26,
                                               "episodes": 100}
    verdicts = {(v["algo"], v["task"]): v for v in cell_verdicts(table)}
    a3c = verdicts["a3c", "bipedal-walker"]
    assert a3c["beaten"] and a3c["within_one_se"]
    assert a3c["se"] == pytest.approx(136.19 / np.sqrt(99))
    assert a3c["ci95"][0] < 185.33 < a3c["ci95"][1]
    assert verdicts["dqn", "bipedal-walker"]["beaten"]
    assert not verdicts["dqn", "bipedal-walker"]["within_one_se"]
    assert verdicts["dqn", "bipedal-walker-hardcore"]["status"] == "short"
    text = format_table(table)
    assert "185.33 **beaten** (within one s.e.)" in text
    assert "against 185.33 (by less than one standard error, 13.69)" in text
    assert "Not beaten: " in text and "DQN BipedalWalkerHardcore 14.84 [" in text


def test_the_shipped_agents_and_measurements_stay_under_40_mb():
    """Issue 14's limit, which issue 39 restates for all of notebooks/agents/: every file git
    keeps counted, runs training across sessions in training/ included (decimal megabytes; a
    run in progress keeps its replay memory beside it, which git ignores)."""
    import subprocess

    from rlcourse.reproduce import AGENTS_DIR

    ignored = set(subprocess.run(
        ["git", "ls-files", "--others", "--ignored", "--exclude-standard", "."],
        cwd=AGENTS_DIR, capture_output=True, text=True, check=False).stdout.split())
    sizes = {path: path.stat().st_size for path in AGENTS_DIR.rglob("*")
             if path.is_file() and str(path.relative_to(AGENTS_DIR)) not in ignored}
    # A pixel run's resumable state holds the report's network (1.7M weights, 6.7 MB) three
    # times (the shared network, its RMSProp statistics, keep-best's copy of the kept network):
    # a run like that needs room made for it while it trains. Stopped runs keep their curves,
    # logs (gzipped) and kept network but no resumable state.
    training = sum(size for path, size in sizes.items()
                   if path.relative_to(AGENTS_DIR).parts[0] == "training")
    largest = sorted(sizes, key=sizes.get)[-3:]
    assert sum(sizes.values()) < 40_000_000, (
        f"notebooks/agents holds {sum(sizes.values()):,} bytes ({training:,} in training/); "
        "the largest files: "
        + ", ".join(f"{path.relative_to(AGENTS_DIR)} ({sizes[path]:,})" for path in largest))


def stored_table(episodes=100):
    """A stored Table 1 with a cell everywhere, each as the stored tables keep it."""
    table = empty_table()
    for algo, row in ENVIRONMENTS.items():
        for task, env_id in row.items():
            table[algo][task] = {"mean": 1.0, "max": 2.0, "std": 0.5, "episodes": episodes,
                                 "env_id": env_id}
    return table


def test_cells_tests_only_the_named_cells_and_takes_the_others_as_stored(agents_dir,
                                                                        monkeypatch):
    from rlcourse.evaluation import EvaluationResult

    ship(agents_dir, "dqn-LunarLander-v3")
    calls = []

    def fake_evaluate(act, env_id, episodes, seed, env_kwargs=None, info_key=None):
        calls.append((env_id, episodes, seed))
        return EvaluationResult(250.0, 10.0, 240.0, 260.0, episodes, (250.0,) * episodes, ())

    monkeypatch.setattr("rlcourse.evaluation.evaluate", fake_evaluate)
    stored = stored_table()
    del stored["a3c"]["lunar-lander"]["env_id"]  # stored before cells recorded it
    stored["ddpg"]["bipedal-walker"] = None  # not trained when it was stored
    table = table_1(cells=["dqn:lunar-lander"], stored=stored)
    assert calls == [("LunarLander-v3", 100, 10_000)]
    assert table["dqn"]["lunar-lander"]["mean"] == 250.0
    assert table["ddpg"]["bipedal-walker"] is None
    for algo, task in [("a3c", "flappy-bird"), ("a3c", "lunar-lander"), ("td3", "lunar-lander")]:
        cell = table[algo][task]
        assert set(cell) == CELL_KEYS and cell["mean"] == 1.0
        assert cell["env_id"] == ENVIRONMENTS[algo][task]
        assert cell["ci95"] == pytest.approx([1.0 - 1.96 * 0.5 / np.sqrt(99),
                                              1.0 + 1.96 * 0.5 / np.sqrt(99)], rel=1e-3)
    assert table["paper"] == empty_table()["paper"]


def test_cells_refuses_stored_cells_it_cannot_take(agents_dir):
    with pytest.raises(ValueError, match=r"no cell 'a3c:flappy' in Table 1; cells are "
                                         r"ALGO:TASK, one of: dqn:flappy-bird, "):
        table_1(cells=["a3c:flappy"], stored=stored_table())
    with pytest.raises(ValueError, match="no cell 'ddpg:flappy-bird'"):  # DDPG has no such cell
        table_1(cells=["ddpg:flappy-bird"], stored=stored_table())
    stored = stored_table()
    stored["a3c"]["flappy-bird"]["env_id"] = "rlcourse/FlappyBirdVector-v0"
    with pytest.raises(ValueError, match=r"a3c:flappy-bird was tested on "
                                         r"rlcourse/FlappyBirdVector-v0, but the table now "
                                         r"tests rlcourse/FlappyBirdPixels-v0; name it"):
        table_1(cells=["dqn:lunar-lander"], stored=stored)
    with pytest.raises(ValueError, match=r"dqn:flappy-bird is over 100 episodes, this table "
                                         r"over 5"):
        table_1(quick=True, cells=["dqn:lunar-lander"], stored=stored_table())
    stored = stored_table()
    del stored["td3"]
    with pytest.raises(ValueError, match="the stored Table 1 has no cell td3:lunar-lander"):
        table_1(cells=["dqn:lunar-lander"], stored=stored)


def test_cli_cells_errors_are_one_line(capsys):
    assert main(["reproduce", "comparison-table-1", "--cells", "a3c:flappy"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rlcourse reproduce: error: no cell 'a3c:flappy'") and \
        err.count("\n") == 1
    assert main(["reproduce", "racetrack-table-iv", "--cells", "a3c:flappy-bird"]) == 2
    assert "--cells applies to comparison-table-1, not racetrack-table-iv" in \
        capsys.readouterr().err


def test_the_stored_table_was_tested_on_the_environments_the_table_names():
    from rlcourse.reproduce import stored_results

    stored = stored_results("comparison-table-1")
    for algo, row in ENVIRONMENTS.items():
        for task, env_id in row.items():
            cell = stored[algo][task]
            assert cell is not None and cell["episodes"] == 100, (algo, task)
            assert cell.get("env_id", env_id) == env_id, (algo, task)
    # the cell made on the report's input since the table moved A3C to pixels records it
    assert stored["a3c"]["flappy-bird"]["env_id"] == "rlcourse/FlappyBirdPixels-v0"


def test_cells_with_the_stored_table_emptied_by_a_redirect_is_one_line(tmp_path, monkeypatch,
                                                                       capsys):
    import rlcourse.reproduce as reproduce

    monkeypatch.setattr(reproduce, "STORED_RESULTS_DIR", tmp_path)
    (tmp_path / "comparison-table-1.json").write_text("")  # `... --json > that file`
    assert main(["reproduce", "comparison-table-1", "--json", "--cells",
                 "dqn:lunar-lander"]) == 1
    err = capsys.readouterr().err
    assert "comparison-table-1.json are empty; a shell redirect" in err and \
        err.count("\n") == 1
