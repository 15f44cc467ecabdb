"""The command line, end to end on small budgets."""

import csv
import json
import re
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

from rlcourse.cli import main


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "cartpole"
    assert main(["train", "reinforce", "--env", "CartPole-v1", "--seed", "3", "--total-steps",
                 "2000", "--out", str(out), "--set", "hidden_sizes=16", "--no-progress"]) == 0
    return out


def test_train_writes_a_complete_run_directory(run_dir):
    assert {p.name for p in run_dir.iterdir()} == {"config.json", "metrics.csv", "model.pt",
                                                   "curve.png", "updates.csv", "resume.pt"}
    config = json.loads((run_dir / "config.json").read_text())
    assert config["algo"] == "reinforce" and config["seed"] == 3
    assert config["config"]["hidden_sizes"] == [16]
    rows = list(csv.DictReader(open(run_dir / "metrics.csv")))
    assert rows and set(rows[0]) >= {"step", "episode", "return", "length", "wall_s"}
    assert [int(r["episode"]) for r in rows] == list(range(1, len(rows) + 1))
    updates = list(csv.DictReader(open(run_dir / "updates.csv")))
    assert list(updates[0]) == ["update", "step", "grad_norm", "loss", "entropy", "value_loss"]
    assert [int(r["update"]) for r in updates] == list(range(1, len(updates) + 1))
    assert 0 < float(updates[0]["entropy"]) <= np.log(2) + 1e-6  # two actions


def test_evaluate_json(run_dir, capsys):
    assert main(["evaluate", str(run_dir), "--episodes", "5", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary) == {"mean", "std", "min", "max", "episodes"}
    assert summary["episodes"] == 5 and summary["min"] <= summary["mean"] <= summary["max"]


def test_a_bad_init_from_is_a_usage_error_that_leaves_no_run_behind(tmp_path, capsys):
    out = tmp_path / "run"
    pendulum_agent = "notebooks/agents/td3-Pendulum-v1"  # read from the repository's root
    cases = [  # (algo, env, init_from, what the error says)
        ("dqn", "CartPole-v1", str(tmp_path / "missing"), "no checkpoint there"),
        ("ddpg", "Pendulum-v1", pendulum_agent, "not a ddpg checkpoint"),
        ("td3", "LunarLanderContinuous-v3", pendulum_agent,
         r"differs from the one this run builds in \['action_high', 'action_low', "
         r"'hidden_sizes', 'obs_dim'\]")]
    for algo, env_id, init_from, message in cases:
        assert main(["train", algo, "--env", env_id, "--total-steps", "100", "--set",
                     f"init_from={init_from}", "--out", str(out), "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert re.search(f"rlcourse train: error: init_from=.*{message}", err), err
        assert "Traceback" not in err and not out.exists()  # the same --out works again
    # A folder that was there before, with a file of the user's, stays with that file only.
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["train", "td3", "--env", "LunarLanderContinuous-v3", "--total-steps", "100",
                 "--set", f"init_from={pendulum_agent}", "--out", str(out),
                 "--no-progress"]) == 2
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_evaluate_on_another_environment_with_the_same_spaces(run_dir, capsys):
    # CartPole-v0 has CartPole-v1's spaces and ends episodes at 200 steps instead of 500.
    assert main(["evaluate", str(run_dir), "--episodes", "3", "--json", "--env",
                 "CartPole-v0"]) == 0
    assert json.loads(capsys.readouterr().out)["max"] <= 200
    assert main(["evaluate", str(run_dir), "--episodes", "1", "--env", "Acrobot-v1"]) == 2
    assert "differ from those of CartPole-v1" in capsys.readouterr().err
    assert main(["evaluate", str(run_dir), "--episodes", "1", "--env", "CartPole-v9"]) == 2
    assert "CartPole-v1" in capsys.readouterr().err


def test_video(run_dir, tmp_path, capsys):
    out = tmp_path / "agent.mp4"
    assert main(["video", str(run_dir), "--out", str(out), "--max-steps", "30"]) == 0
    assert out.stat().st_size > 1000
    assert out.read_bytes()[4:8] == b"ftyp"  # an MP4 container


def test_reproduce_list_and_quick_json(tmp_path, capsys):
    assert main(["reproduce", "--list"]) == 0
    listed = capsys.readouterr().out
    assert "sutton-barto-13.1" in listed and "sutton-barto-13.2" in listed
    assert main(["reproduce", "sutton-barto-13.1", "--quick", "--json", "--out",
                 str(tmp_path)]) == 0
    results = json.loads(capsys.readouterr().out)
    assert results["v_star"] == pytest.approx(-11.657, abs=1e-3)
    assert results["final_mean_return"] < 0
    assert (tmp_path / "figure_13_1.png").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["train", "dqnn", "--env", "CartPole-v1"], "unknown algorithm 'dqnn'; choose one of"),
        (["train", "reinforce", "--env", "CartPol-v1"], "Did you mean CartPole-v1"),
        (["train", "reinforce", "--env", "CartPole-v1", "--set", "alpah=1"],
         "unknown hyperparameter 'alpah'; accepted: "),
        (["train", "reinforce", "--env", "CartPole-v1", "--set", "gamma=high"],
         "gamma takes a value of type float"),
        (["train", "reinforce", "--env", "CartPole-v1", "--set", "gamma=2"],
         "gamma must lie in [0, 1]"),
        (["evaluate", "."], "is not a run directory"),
        (["train", "dqn", "--env", "BipedalWalker-v3"],
         "dqn cannot act in BipedalWalker-v3: its actions are continuous (Box)"),
        (["reproduce", "figure-1"], "unknown reproduction 'figure-1'; choose one of"),
    ],
)
def test_bad_input_gets_a_clear_error(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


TINY_REINFORCE = ["train", "reinforce", "--env", "CartPole-v1", "--seed", "3", "--total-steps",
                  "300", "--set", "hidden_sizes=8", "--no-progress"]


def test_a_second_training_into_a_run_directory_is_refused_unless_told(run_dir, tmp_path,
                                                                        capsys):
    kept = tmp_path / "kept"
    shutil.copytree(run_dir, kept)
    before = {path.name: path.read_bytes() for path in kept.iterdir()}
    assert main([*TINY_REINFORCE, "--out", str(kept)]) == 2
    err = capsys.readouterr().err
    assert "already holds a run (reinforce on CartPole-v1, seed 3, trained)" in err
    assert "--overwrite" in err
    assert {path.name: path.read_bytes() for path in kept.iterdir()} == before  # untouched

    # --overwrite replaces the run's own files, keeps anything else, and is not recorded.
    (kept / "notes.txt").write_text("mine")
    assert main([*TINY_REINFORCE, "--out", str(kept), "--overwrite"]) == 0
    config = json.loads((kept / "config.json").read_text())
    assert "--overwrite" not in config["command"] and config["config"]["hidden_sizes"] == [8]
    assert (kept / "model.pt").read_bytes() != before["model.pt"]
    assert (kept / "notes.txt").read_text() == "mine"


def test_a_folder_a_live_training_writes_to_is_refused_even_with_overwrite(tmp_path, capsys):
    from rlcourse.runs import RunDirectory

    busy = tmp_path / "busy"
    live = RunDirectory(busy, {"algo": "reinforce", "env_id": "CartPole-v1"})
    try:
        assert main([*TINY_REINFORCE, "--out", str(busy), "--overwrite"]) == 2
        assert f"another training is writing to {busy} right now" in capsys.readouterr().err
        assert json.loads((busy / "config.json").read_text()) == live.config
    finally:
        live.close()
    assert main([*TINY_REINFORCE, "--out", str(busy), "--overwrite"]) == 0


def test_a_killed_training_leaves_its_folder_free(tmp_path):
    """The lock belongs to the process: one killed with SIGKILL holds nothing."""
    folder = tmp_path / "killed"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from rlcourse.runs import RunDirectory; "
         f"RunDirectory({str(folder)!r}, {{'algo': 'dqn', 'env_id': 'CartPole-v1'}}); "
         "print('locked', flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        from rlcourse.runs import RunDirectory

        with pytest.raises(ValueError, match="another training is writing to"):
            RunDirectory(folder, {}, overwrite=True)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    RunDirectory(folder, {"algo": "dqn", "env_id": "CartPole-v1"}, overwrite=True).close()


def test_out_naming_a_file_is_refused(tmp_path, capsys):
    (tmp_path / "file").write_text("not a folder")
    assert main([*TINY_REINFORCE, "--out", str(tmp_path / "file")]) == 2
    assert "is a file; a run directory must be a folder" in capsys.readouterr().err


@pytest.mark.parametrize(("text", "message"), [
    ('{"algo": "reinforce", "env_id": ', "is not valid JSON (Expecting value at line 1"),
    ("[1, 2]", "holds a JSON list, expected the object"),
    ('{"algo": "reinforce"}', "lacks the key 'env_id'"),
])
def test_a_malformed_config_json_is_named_with_what_is_wrong(run_dir, tmp_path, text, message,
                                                             capsys):
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "model.pt").write_bytes((run_dir / "model.pt").read_bytes())
    (broken / "config.json").write_text(text)
    assert main(["evaluate", str(broken), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert str(broken / "config.json") in err and message in err
    assert "Traceback" not in err


def test_a_long_run_rewrites_its_episodes_every_minute(tmp_path):
    from rlcourse.runs import EpisodeLog, RunDirectory

    now = [0.0]
    run = RunDirectory(tmp_path / "run", {"algo": "dqn", "env_id": "CartPole-v1"})
    write = run.episode_writer(every_s=60.0, clock=lambda: now[0])
    log = EpisodeLog()
    log.add(10, 1.0, 10, 0.1)
    now[0] = 59.0
    assert write(10, log) is False and not (run.path / "metrics.csv").exists()
    now[0] = 61.0
    assert write(10, log) is False
    log.add(30, 2.0, 20, 0.2)
    assert len((run.path / "metrics.csv").read_text().splitlines()) == 2  # header + 1 episode
    now[0] = 130.0
    write(30, log)
    assert len((run.path / "metrics.csv").read_text().splitlines()) == 3


def test_train_hands_the_episode_writer_to_the_trainer(tmp_path, monkeypatch):
    from rlcourse.runs import RunDirectory

    calls = []

    def episode_writer(self, every_s=60.0):
        def record(steps, log):
            calls.append(steps)
            return False
        return record

    monkeypatch.setattr(RunDirectory, "episode_writer", episode_writer)
    assert main(["train", "reinforce", "--env", "CartPole-v1", "--total-steps", "300",
                 "--out", str(tmp_path / "r"), "--set", "hidden_sizes=8", "--no-progress"]) == 0
    assert calls and calls == sorted(calls)  # the trainer's reports reach the episode writer


def _signal_once_after(monkeypatch, signum: int, steps_before: int) -> list[int]:
    """Make the training send itself ``signum`` once, at its first report past
    ``steps_before`` steps; returns the list that records the step it was sent at."""
    import os

    from rlcourse.runs import RunDirectory

    sent: list[int] = []

    def episode_writer(self, every_s=60.0):
        def send_once(steps, log):
            if steps > steps_before and not sent:
                sent.append(steps)
                os.kill(os.getpid(), signum)
            return False
        return send_once

    monkeypatch.setattr(RunDirectory, "episode_writer", episode_writer)
    return sent


def _train_long_with_handlers(out, handlers):
    """Train REINFORCE on a budget it will not finish into ``out``, with the signal
    ``handlers`` installed; check the training put each back, restore the suite's, and
    return the exit code."""
    import signal

    previous = {signum: signal.signal(signum, handler) for signum, handler in handlers.items()}
    try:
        code = main(["train", "reinforce", "--env", "CartPole-v1", "--seed", "0",
                     "--total-steps", "100000000", "--out", str(out), "--no-progress"])
        for signum, handler in handlers.items():
            assert signal.getsignal(signum) is handler
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return code


def test_ctrl_c_stops_a_training_whose_run_directory_is_then_complete(tmp_path, capsys,
                                                                      monkeypatch):
    import signal

    pressed = _signal_once_after(monkeypatch, signal.SIGINT, 5_000)
    # A suite started in the background inherits SIGINT ignored; a terminal's Ctrl-C meets
    # Python's default handler, which is what a student has.
    out = tmp_path / "stopped"
    code = _train_long_with_handlers(out, {signal.SIGINT: signal.default_int_handler})
    err = capsys.readouterr().err
    assert code == 130 and "stopped by Ctrl-C or SIGTERM at step" in err
    config = json.loads((out / "config.json").read_text())
    assert pressed and config["stopped_early_at_step"] >= pressed[0]
    assert config["stopped_early_at_step"] < 100_000
    assert config["train_wall_s"] > 0
    assert (out / "curve.png").is_file() and (out / "metrics.csv").is_file()
    assert main(["evaluate", str(out), "--episodes", "2", "--json"]) == 0


def test_sigterm_stops_a_background_training_with_its_state_saved(tmp_path, capsys, monkeypatch):
    """`kill PID` (or a session that ends) stops a run started in the background, which ignores
    SIGINT, as the first Ctrl-C does: the run directory whole and resumable."""
    import signal

    sent = _signal_once_after(monkeypatch, signal.SIGTERM, 3_000)
    out = tmp_path / "terminated"
    code = _train_long_with_handlers(out, {signal.SIGINT: signal.SIG_IGN,  # as a background
                                           signal.SIGTERM: signal.SIG_DFL})  # job has them
    assert code == 130 and "SIGTERM: stopping at the next moment" in capsys.readouterr().err
    assert sent and json.loads((out / "config.json").read_text())["stopped_early_at_step"] < 100_000
    assert (out / "resume.pt").is_file()


def test_a_process_forked_during_training_still_ends_on_sigterm():
    import os
    import signal

    from rlcourse.training import StopOnInterrupt

    previous = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        with StopOnInterrupt() as interrupt:
            ready, ready_w = os.pipe()
            child = os.fork()
            if child == 0:  # a worker: waits to be stopped by its parent
                try:
                    os.write(ready_w, b"x")  # past fork's own handling of signals
                    signal.pause()
                finally:
                    os._exit(0)
            os.read(ready, 1)
            os.kill(child, signal.SIGTERM)
            _, status = os.waitpid(child, 0)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGTERM
        assert not interrupt.requested
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_every_trainer_takes_the_runtime_callbacks_and_every_common_setting():
    import inspect

    from rlcourse.algos.registry import ALGORITHMS
    from rlcourse.training import RunConfig

    for name, algorithm in ALGORITHMS.items():
        assert issubclass(algorithm.config_type(), RunConfig), name
        parameters = list(inspect.signature(algorithm.train()).parameters)
        assert parameters[:3] == ["config", "progress", "callbacks"], name


@pytest.mark.parametrize("argv", [
    ["dqn", "--env", "CartPole-v1", "--set", "learning_starts=100", "--set", "hidden_sizes=16"],
    ["a2c", "--env", "CartPole-v1", "--set", "hidden_sizes=16"],
    ["ddpg", "--env", "Pendulum-v1", "--set", "learning_starts=100",
     "--set", "actor_hidden_sizes=16", "--set", "critic_hidden_sizes=16"],
], ids=["dqn", "a2c", "ddpg"])
def test_a_run_that_dies_keeps_its_evaluations_in_config_json(tmp_path, monkeypatch, argv):
    """A run killed mid-way (here the trainer's callback raises after the second evaluation)
    never reaches ``finish``; its config.json says what every evaluation so far scored."""
    from rlcourse.runs import RunDirectory

    out = tmp_path / "died"

    def episode_writer(self, every_s=60.0):
        def die_after_two_evaluations(steps, log):
            if len(json.loads((out / "config.json").read_text()).get("evaluations", [])) >= 2:
                raise RuntimeError("the machine went away")
            return False
        return die_after_two_evaluations

    monkeypatch.setattr(RunDirectory, "episode_writer", episode_writer)
    with pytest.raises(RuntimeError, match="the machine went away"):
        main(["train", *argv, "--seed", "0", "--total-steps", "100000", "--out", str(out),
              "--set", "eval_interval=400", "--set", "eval_episodes=2", "--no-progress"])
    config = json.loads((out / "config.json").read_text())
    evaluations = config["evaluations"]
    assert "train_wall_s" not in config  # the run never finished
    assert len(evaluations) == 2 and all(set(e) == {"steps", "mean", "std"} for e in evaluations)
    assert 400 <= evaluations[0]["steps"] < evaluations[1]["steps"] < 100_000
    best = max(evaluations, key=lambda e: e["mean"])  # the earliest of ties
    assert config["selected_step"] == best["steps"] and (out / "model.pt").is_file()


def test_a_training_that_ignores_sigint_keeps_ignoring_it(tmp_path):
    import signal

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        assert main(["train", "reinforce", "--env", "CartPole-v1", "--total-steps", "2000",
                     "--out", str(tmp_path / "run"), "--no-progress"]) == 0
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)
