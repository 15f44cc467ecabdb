"""`rlcourse reproduce learning-curves`: every algorithm with the same seeds through the
command line's own training path, a 100-episode test of each kept agent, one summary file;
and the stored sweeps and tables the lesson-09 notebook reads."""

import gzip
import json
import shlex

import numpy as np
import pytest

from rlcourse.cli import main
from rlcourse.codesize import code_lines, package_code_lines
from rlcourse.reproduce import AGENTS_DIR, REPRODUCTIONS, stored_results
from rlcourse.reproduce.learning_curves import (
    SLIM_ALSO_KEEPS,
    SLIM_KEEP,
    default_algos,
    evaluate_run,
    parse_algo_spec,
    read_summary,
    summary_table,
    sweep,
    train_command,
)
from rlcourse.runs import read_metrics


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory):
    """2 algorithms x 2 seeds in quick mode, 3 test episodes each."""
    out = tmp_path_factory.mktemp("sweep")
    summary = sweep("CartPole-v1", [0, 1], out, algos=["ppo", "actor-critic:psi=return"],
                    episodes=3, quick=True, slim=True, log=lambda message: None)
    return out, summary


def test_tiny_sweep_writes_ordinary_run_directories_and_one_summary(tiny_sweep):
    out, summary = tiny_sweep
    assert read_summary(out) == json.loads(json.dumps(summary))
    assert list(summary["algos"]) == ["ppo", "actor-critic-psi=return"]
    assert summary["algos"]["actor-critic-psi=return"]["set"] == ["psi=return"]
    for entry in summary["algos"].values():
        assert [run["seed"] for run in entry["runs"]] == [0, 1]
        for run in entry["runs"]:
            run_dir = out / run["dir"]
            assert sorted(p.name for p in run_dir.iterdir()) == ["config.json",
                                                                 "metrics.csv.gz", "model.pt"]
            config = json.loads((run_dir / "config.json").read_text())
            assert config["command"].startswith(f"rlcourse train {entry['algo']} --env "
                                                f"CartPole-v1 --seed {run['seed']}")
            assert config["quick"] is True
            assert len(run["test_returns"]) == 3
            assert run["train_steps"] > 0 and run["train_wall_s"] > 0
    assert "--set psi=return" in summary["algos"]["actor-critic-psi=return"]["runs"][0]["command"]
    assert summary["command"].startswith("rlcourse reproduce learning-curves --env CartPole-v1")


def test_the_summary_s_test_returns_are_the_evaluation_of_the_kept_agent(tiny_sweep):
    out, summary = tiny_sweep
    run = summary["algos"]["ppo"]["runs"][1]
    assert evaluate_run(out / run["dir"], 3) == pytest.approx(run["test_returns"])


def test_seeds_give_the_same_training_again(tiny_sweep, tmp_path):
    out, summary = tiny_sweep
    again = sweep("CartPole-v1", [1], tmp_path, algos=["actor-critic:psi=return"], episodes=3,
                  quick=True, log=lambda message: None)
    first = summary["algos"]["actor-critic-psi=return"]["runs"][1]
    assert again["algos"]["actor-critic-psi=return"]["runs"][0]["test_returns"] == \
        first["test_returns"]
    # The slim run's log is the gzipped CSV of the same episodes (wall-clock seconds aside).
    before = gzip.decompress((out / first["dir"] / "metrics.csv.gz").read_bytes())
    after = (tmp_path / first["dir"] / "metrics.csv").read_text().splitlines()
    assert [row.rsplit(",", 1)[0] for row in before.decode().splitlines()] == \
        [row.rsplit(",", 1)[0] for row in after]
    assert read_metrics(out / first["dir"])["return"] == read_metrics(tmp_path / first["dir"])[
        "return"]


def test_a_sweep_run_again_keeps_its_finished_runs_and_trains_what_is_missing(tiny_sweep,
                                                                              tmp_path):
    import shutil

    first, summary = tiny_sweep
    out = tmp_path / first.name
    shutil.copytree(first, out)  # the same folder name: the recorded commands name it
    run = summary["algos"]["ppo"]["runs"][0]
    metrics_before = (out / run["dir"] / "metrics.csv.gz").read_bytes()
    (out / "ppo-seed1" / "model.pt").unlink()  # as if the sweep had been stopped there
    (out / run["dir"] / "weights.json").write_text("{}")  # the half-precision check's record
    (out / run["dir"] / "curve.png").write_bytes(b"")  # what --slim removes
    messages = []
    again = sweep("CartPole-v1", [0, 1], out, algos=["ppo"], episodes=3, quick=True,
                  slim=True, log=messages.append)
    assert any("ppo seed 0: kept the finished run" in message for message in messages)
    assert any(message.startswith("ppo seed 1: rlcourse train ppo") for message in messages)
    assert (out / run["dir"] / "metrics.csv.gz").read_bytes() == metrics_before
    assert sorted(p.name for p in (out / run["dir"]).iterdir()) == [
        "config.json", "metrics.csv.gz", "model.pt", "weights.json"]
    assert [r["test_returns"] for r in again["algos"]["ppo"]["runs"]] == \
        [r["test_returns"] for r in summary["algos"]["ppo"]["runs"]]


def test_a_run_stopped_by_ctrl_c_is_not_kept_as_finished(tiny_sweep, tmp_path):
    import shutil

    from rlcourse.reproduce.learning_curves import finished_run

    first, summary = tiny_sweep
    run = summary["algos"]["ppo"]["runs"][0]
    argv = shlex.split(run["command"])[1:]
    assert finished_run(first / run["dir"], argv, quick=True)
    assert not finished_run(first / run["dir"], argv, quick=False)
    stopped = tmp_path / run["dir"]
    shutil.copytree(first / run["dir"], stopped)
    config = json.loads((stopped / "config.json").read_text())
    config["stopped_early_at_step"] = 1_000
    (stopped / "config.json").write_text(json.dumps(config))
    assert not finished_run(stopped, argv, quick=True)


def test_summary_table_rows(tiny_sweep):
    _, summary = tiny_sweep
    rows = {row["algo"]: row for row in summary_table(summary, n_resamples=100)}
    for row in rows.values():
        assert row["mean_ci"][0] <= row["mean"] <= row["mean_ci"][1]
        assert row["iqm_ci"][0] <= row["iqm"] <= row["iqm_ci"][1]
        assert row["runs"] == 2


def test_algorithm_specs_and_defaults():
    assert parse_algo_spec("dqn") == ("dqn", "dqn", [])
    assert parse_algo_spec("actor-critic:psi=q,critic_updates=5") == (
        "actor-critic-psi=q-critic_updates=5", "actor-critic", ["psi=q", "critic_updates=5"])
    assert default_algos("CartPole-v1") == ["reinforce", "dqn", "a2c", "actor-critic", "ppo",
                                            "a3c"]
    assert default_algos("LunarLander-v3") == ["dqn", "a2c", "ppo", "a3c"]
    assert default_algos("LunarLanderContinuous-v3") == ["ppo", "ddpg", "td3"]
    assert set(default_algos("rlcourse/ContinuousCartPole-v0")) >= {"ddpg", "td3"}
    argv = train_command("a3c", "CartPole-v1", 3, "d")
    assert argv[:6] == ["train", "a3c", "--env", "CartPole-v1", "--seed", "3"]
    assert argv[argv.index("--workers") + 1] == "2"
    quick = train_command("td3", "rlcourse/ContinuousCartPole-v0", 0, "d", quick=True)
    assert quick[quick.index("--total-steps") + 1] == "1500"


@pytest.mark.parametrize("argv, message", [
    (["--env", "CartPol-v1"], "unknown environment"),
    (["--env", "CartPole-v1", "--algos", "sac"], "unknown algorithm 'sac'"),
    (["--env", "CartPole-v1", "--algos", "ddpg"], "ddpg cannot act in CartPole-v1"),
    (["--env", "CartPole-v1", "--algos", "ppo", "ppo"], "each algorithm may appear once"),
    (["--env", "CartPole-v1", "--algos", "ppo:clip"], "'clip' is not key=value"),
    (["--env", "CartPole-v1", "--seeds", "1", "1"], "seeds must differ"),
    (["--env", "CartPole-v1", "--episodes", "0"], "--episodes must be at least 1"),
    (["--env", "Acrobot-v1"], "no algorithm of the registry has tuned defaults"),
    (["--seeds", "0"], "needs --env"),
    (["--env", "CartPole-v1", "--train"], "trains its agents itself"),
])
def test_cli_bad_input_is_a_one_line_usage_error(argv, message, tmp_path, capsys):
    if "--out" not in argv:
        argv = [*argv, "--out", str(tmp_path / "out")]
    assert main(["reproduce", "learning-curves", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_cli_needs_out_and_other_reproductions_refuse_the_sweep_s_options(capsys):
    assert main(["reproduce", "learning-curves", "--env", "CartPole-v1"]) == 2
    assert "needs --out DIR" in capsys.readouterr().err
    assert main(["reproduce", "racetrack-table-iv", "--env", "CartPole-v1"]) == 2
    assert "--env applies to learning-curves, not racetrack-table-iv" in capsys.readouterr().err


def test_cli_runs_a_tiny_sweep_with_json(tmp_path, capsys):
    code = main(["reproduce", "learning-curves", "--env", "CartPole-v1", "--seeds", "0",
                 "--algos", "ppo", "--episodes", "2", "--quick", "--json",
                 "--out", str(tmp_path)])
    assert code == 0
    results = json.loads(capsys.readouterr().out)  # the trainings' output went to stderr
    assert results["algos"]["ppo"]["runs"][0]["seed"] == 0
    assert (tmp_path / "summary.json").is_file()
    assert "learning-curves" in REPRODUCTIONS


def test_code_lines_skip_blanks_comments_and_docstrings():
    source = '"""Module\ndocstring."""\n\n# a comment\nimport os  # trailing\n\n\n' \
             'def f(x):\n    """Doc."""\n    return (x +\n            1)\n'
    assert code_lines(source) == 4  # import, def, and the two lines of the return
    counts = package_code_lines("algos")
    assert {"reinforce", "dqn", "ppo", "td3", "base", "registry"} <= set(counts)
    assert "__init__" not in counts and all(n > 0 for n in counts.values())


# --- the stored measurements the notebook reads ------------------------------------------------

STORED = AGENTS_DIR / "comparison-CartPole-v1"


def test_the_stored_cartpole_sweep_holds_every_algorithm_with_5_seeds_and_100_episodes():
    summary = read_summary(STORED)
    assert summary["quick"] is False and summary["seeds"] == [0, 1, 2, 3, 4]
    assert set(default_algos("CartPole-v1")) <= set(summary["algos"])
    for entry in summary["algos"].values():
        assert [run["seed"] for run in entry["runs"]] == [0, 1, 2, 3, 4]
        assert all(len(run["test_returns"]) == 100 for run in entry["runs"])
        for run in entry["runs"]:
            assert (STORED / run["dir"] / "metrics.csv.gz").is_file()


# The LunarLander sweeps were trained in parts, a few algorithms per working session (five seeds
# of all seven took 12.9 hours on 2 cores); every algorithm of each sweep is trained.
LUNAR_SWEEPS = {"LunarLander-v3": {"ppo", "dqn", "a2c", "a3c"},
                "LunarLanderContinuous-v3": {"ppo", "td3", "ddpg"}}


@pytest.mark.parametrize("env_id", sorted(LUNAR_SWEEPS))
def test_the_stored_lunar_lander_sweeps_hold_5_seeds_of_default_settings(env_id):
    folder = AGENTS_DIR / f"comparison-{env_id}"
    summary = read_summary(folder)
    assert summary["env_id"] == env_id and summary["quick"] is False
    assert summary["seeds"] == [0, 1, 2, 3, 4] and summary["test_episodes"] == 100
    # every algorithm the sweep trains by default has its five seeds
    assert LUNAR_SWEEPS[env_id] == set(summary["algos"]) == set(default_algos(env_id))
    for label, entry in summary["algos"].items():
        assert [run["seed"] for run in entry["runs"]] == [0, 1, 2, 3, 4]
        for run in entry["runs"]:
            run_dir = folder / run["dir"]
            assert len(run["test_returns"]) == 100
            # --slim, and the half-precision check's record (rlcourse.tools.half_precision)
            names = {path.name for path in run_dir.iterdir()}
            assert set(SLIM_KEEP) <= names <= {*SLIM_KEEP, *SLIM_ALSO_KEEPS}
            # Each run is the algorithm's tuned defaults with its seed, nothing else.
            recorded = shlex.split(json.loads((run_dir / "config.json").read_text())["command"])
            expected = train_command(label, env_id, run["seed"], run_dir)
            assert recorded[1:recorded.index("--out")] == expected[:expected.index("--out")]


def test_a_stored_sweep_cell_is_current():
    """Re-test one stored agent (REINFORCE, seed 0) over its 100 episodes."""
    summary = read_summary(STORED)
    run = summary["algos"]["reinforce"]["runs"][0]
    assert evaluate_run(STORED / run["dir"], 100) == pytest.approx(run["test_returns"])


def test_the_stored_table_1_is_current_for_dqn_on_lunarlander():
    """The notebook reads Table 1 from its JSON; re-evaluate its cheapest cell. The tolerance
    is for other CPUs: their floating-point rounding moves this 100-episode mean by about 0.1
    (260.05 and 260.15 measured on two machines), while another agent would move it by far more."""
    from rlcourse.evaluation import evaluate
    from rlcourse.reproduce.comparison import TEST_SEED, load_agent

    stored = stored_results("comparison-table-1")
    cell = stored["dqn"]["lunar-lander"]
    result = evaluate(load_agent("dqn", "lunar-lander"), "LunarLander-v3", cell["episodes"],
                      TEST_SEED)
    assert cell["episodes"] == 100
    assert result.mean == pytest.approx(cell["mean"], abs=1.0)
    assert result.std == pytest.approx(cell["std"], abs=1.0)
    assert result.max == pytest.approx(cell["max"], abs=1.0)


def test_the_stored_table_iv_has_the_paper_s_columns():
    stored = stored_results("racetrack-table-iv")
    assert set(stored["ppo"]) == {"0", "3", "8"}
    assert all(cell["episodes"] == 100 for cell in stored["ppo"].values())
    assert stored["paper"]["ppo"] == {"0": 152.0, "3": 126.0, "8": 72.0}
    assert np.isfinite([cell["mean"] for cell in stored["ppo"].values()]).all()
    # Issue 39: every cell carries the bootstrap interval of its mean, as --json writes it now.
    for algo in ("ppo", "ddpg", "a3c"):
        for vehicles, cell in stored[algo].items():
            low, high = cell["ci95"]
            assert low <= cell["mean"] <= high, (algo, vehicles)
            if cell["std"] > 1e-6:
                assert high - low > 2 * cell["std"] / np.sqrt(cell["episodes"]), (algo, vehicles)
