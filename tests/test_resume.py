"""``rlcourse train --resume DIR``: a run killed and resumed ends exactly as the run never
stopped (bit for bit, on the same machine), A3C resumes from its shared state, and bad states
are refused in one line without losing anything."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from rlcourse.checkpoints import load_checkpoint
from rlcourse.cli import main
from rlcourse.resumable import PREVIOUS_STATE_FILE, STATE_FILE
from rlcourse.runs import read_metrics

# Short budgets that still cross many checkpoints (one every 180 ms of training) and, for the
# evaluating runs, keep-best evaluations on both sides of the kill.
RUNS = {
    "reinforce": ["reinforce", "--env", "CartPole-v1", "--total-steps", "4000",
                  "--set", "episodes_per_batch=4"],
    "dqn": ["dqn", "--env", "CartPole-v1", "--total-steps", "3000", "--set",
            "learning_starts=500", "--set", "eval_interval=1000", "--set", "eval_episodes=2",
            "--set", "stop_return=inf", "--set", "hidden_sizes=64,64"],
    "a2c": ["a2c", "--env", "CartPole-v1", "--total-steps", "12000", "--set",
            "eval_interval=4000", "--set", "eval_episodes=2", "--set", "stop_return=inf"],
    "ppo": ["ppo", "--env", "rlcourse/ContinuousCartPole-v0", "--total-steps", "3072",
            "--set", "num_envs=2", "--set", "n_steps=256", "--set", "normalize_rewards=true",
            "--set", "normalize_observations=true"],
    "ddpg": ["ddpg", "--env", "Pendulum-v1", "--total-steps", "1200", "--set",
             "learning_starts=300", "--set", "batch_size=32", "--set",
             "exploration_noise=ornstein-uhlenbeck", "--set", "eval_interval=400",
             "--set", "eval_episodes=1"],
    "td3": ["td3", "--env", "Pendulum-v1", "--total-steps", "1200", "--set",
            "learning_starts=300", "--set", "batch_size=32"],
}
FAST_CHECKPOINTS = ["--set", "checkpoint_minutes=0.003", "--seed", "3", "--no-progress"]


def cli(*words, wait=True):
    command = [sys.executable, "-m", "rlcourse.cli", *words]
    env = {**os.environ, "RLCOURSE_QUICK": "0"}
    if wait:
        return subprocess.run(command, capture_output=True, text=True, env=env, timeout=600)
    return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)


def kill_after_a_checkpoint(run_dir: Path, args: list[str], min_steps: int,
                            out: bool = True) -> int:
    """Start ``rlcourse train ARGS [--out RUN_DIR]``, SIGKILL it once it has saved a state
    past ``min_steps``; the state's step."""
    process = cli("train", *args, *(["--out", str(run_dir)] if out else []), wait=False)
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline:
            state = run_dir / STATE_FILE
            if state.is_file():
                try:
                    steps = torch.load(state, weights_only=True)["steps"]
                except Exception:  # noqa: BLE001  (being replaced this very moment)
                    steps = 0
                if steps >= min_steps:
                    process.send_signal(signal.SIGKILL)
                    process.wait()
                    return int(torch.load(state, weights_only=True)["steps"])
            if process.poll() is not None:
                pytest.fail(f"the training ended before it was killed: "
                            f"{process.stderr.read()}")
            time.sleep(0.02)
    finally:
        if process.poll() is None:
            process.kill()
    pytest.fail("no resumable state appeared")


def same_networks(a: Path, b: Path) -> None:
    first, second = load_checkpoint(a / "model.pt"), load_checkpoint(b / "model.pt")
    assert first["selected_step"] == second["selected_step"]
    for name, entry in first["networks"].items():
        other = second["networks"][name]["state"]
        for key, tensor in entry["state"].items():
            assert torch.equal(tensor, other[key]), f"{name}.{key} differs"


@pytest.mark.parametrize("algo", sorted(RUNS))
def test_a_killed_run_resumed_ends_exactly_as_the_run_never_stopped(tmp_path, algo):
    args = [*RUNS[algo], *FAST_CHECKPOINTS]
    whole = cli("train", *args, "--out", str(tmp_path / "whole"))
    assert whole.returncode == 0, whole.stderr
    total = int(args[args.index("--total-steps") + 1])
    stopped_at = kill_after_a_checkpoint(tmp_path / "killed", args, total // 3)
    assert 0 < stopped_at < total
    resumed = cli("train", "--resume", str(tmp_path / "killed"), "--no-progress")
    assert resumed.returncode == 0, resumed.stderr

    same_networks(tmp_path / "whole", tmp_path / "killed")
    a, b = read_metrics(tmp_path / "whole"), read_metrics(tmp_path / "killed")
    for column in ("step", "episode", "return", "length"):
        assert a[column] == b[column], column
    assert ((tmp_path / "whole" / "updates.csv").read_text()
            == (tmp_path / "killed" / "updates.csv").read_text())
    config_a = json.loads((tmp_path / "whole" / "config.json").read_text())
    config_b = json.loads((tmp_path / "killed" / "config.json").read_text())
    assert config_a.get("evaluations") == config_b.get("evaluations")
    assert [r["at_step"] for r in config_b["resumes"]] == [stopped_at]
    assert config_b["command"] == config_a["command"].replace(
        str(tmp_path / "whole"), str(tmp_path / "killed"))


def test_a3c_resumes_from_its_shared_network_and_keeps_its_evaluations(tmp_path):
    args = ["a3c", "--env", "CartPole-v1", "--workers", "1", "--total-steps", "20000",
            "--set", "eval_interval=4000", "--set", "eval_episodes=2",
            "--set", "stop_return=inf", *FAST_CHECKPOINTS]
    stopped_at = kill_after_a_checkpoint(tmp_path / "run", args, 9_000)
    before = json.loads((tmp_path / "run" / "config.json").read_text()).get("evaluations", [])
    resumed = cli("train", "--resume", str(tmp_path / "run"), "--no-progress")
    assert resumed.returncode == 0, resumed.stderr
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    metrics = read_metrics(tmp_path / "run")
    assert config["resumes"][0]["at_step"] == stopped_at
    assert max(metrics["step"]) > 19_000 and min(metrics["step"]) < stopped_at
    steps = [e["steps"] for e in config["evaluations"]]
    assert steps[:len(before)] == [e["steps"] for e in before] and steps[-1] >= 20_000
    assert len(steps) == 5  # 4k, 8k, 12k, 16k and the end


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "dqn"
    assert main(["train", "dqn", "--env", "CartPole-v1", "--total-steps", "1500", "--set",
                 "learning_starts=200", "--set", "eval_interval=0", "--set",
                 "checkpoint_minutes=0.001", "--out", str(out), "--no-progress"]) == 0
    assert (out / STATE_FILE).is_file()
    return out


def copy_run(source: Path, target: Path) -> Path:
    import shutil

    shutil.copytree(source, target)
    return target


def test_a_finished_run_trains_on_with_a_larger_budget(tmp_path, finished_run, capsys):
    run = copy_run(finished_run, tmp_path / "run")
    assert main(["train", "--resume", str(run), "--total-steps", "2500", "--no-progress"]) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["config"]["total_steps"] == 2500
    assert config["resumes"][0]["total_steps"] == 2500
    assert read_metrics(run)["step"][-1] > 2_300  # the last episode ends near the budget


def error_of(capsys, argv) -> str:
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def test_bad_resumes_are_refused_in_one_line_and_change_nothing(tmp_path, finished_run,
                                                                capsys):
    run = copy_run(finished_run, tmp_path / "run")
    before = {p.name: p.read_bytes() for p in run.iterdir()}

    empty = tmp_path / "empty"
    empty.mkdir()
    assert "not a run directory" in error_of(capsys, ["train", "--resume", str(empty)])
    stateless = copy_run(finished_run, tmp_path / "stateless")
    for path in stateless.glob("resume*"):
        path.unlink()
    assert "holds no resumable state" in error_of(capsys, ["train", "--resume",
                                                           str(stateless)])
    assert "below the" in error_of(capsys, ["train", "--resume", str(run), "--total-steps",
                                            "100"])
    assert "--seed cannot be given" in error_of(capsys, ["train", "--resume", str(run),
                                                         "--seed", "1"])
    # A setting other than the budget changed since: refused, naming it.
    state = torch.load(run / STATE_FILE, weights_only=True)
    state["config"]["gamma"] = 0.5
    torch.save(state, run / STATE_FILE)
    message = error_of(capsys, ["train", "--resume", str(run)])
    assert "['gamma']" in message and "only the budget may change" in message
    # Another algorithm's state.
    state["algo"] = "a2c"
    torch.save(state, run / STATE_FILE)
    assert "written by 'a2c'" in error_of(capsys, ["train", "--resume", str(run)])
    # Another version of the format.
    state["algo"], state["format"] = "dqn", 99
    torch.save(state, run / STATE_FILE)
    assert "format 99" in error_of(capsys, ["train", "--resume", str(run)])
    # A state cut short: refused by name, and the one before is named and kept.
    (run / STATE_FILE).write_bytes(before[STATE_FILE][: len(before[STATE_FILE]) // 2])
    (run / PREVIOUS_STATE_FILE).write_bytes(before[STATE_FILE])
    message = error_of(capsys, ["train", "--resume", str(run)])
    assert f"{run / STATE_FILE} is corrupt or cut short" in message
    assert str(run / PREVIOUS_STATE_FILE) in message
    assert (run / PREVIOUS_STATE_FILE).read_bytes() == before[STATE_FILE]
    for name in ("config.json", "model.pt", "metrics.csv"):
        assert (run / name).read_bytes() == before[name], name


def test_shipped_agents_carry_no_resumable_state():
    # Runs still training across sessions live in notebooks/agents/training/, with theirs.
    agents = Path(__file__).parents[1] / "notebooks" / "agents"
    leftovers = [p for p in agents.rglob("*") if "training" not in p.relative_to(agents).parts
                 and (p.name in (STATE_FILE, PREVIOUS_STATE_FILE)
                      or (p.name.startswith("resume-") and p.suffix == ".npz"))]
    assert not leftovers


def test_a_sweep_resumes_its_unfinished_run_from_its_state(tmp_path):
    from rlcourse.reproduce.learning_curves import parse_algo_spec, sweep, sweep_request

    spec = "reinforce:total_steps=6000,checkpoint_minutes=0.001,episodes_per_batch=4"
    label, name, assignments = parse_algo_spec(spec)
    run_dir = tmp_path / "sweep" / f"{label}-seed0"
    request = sweep_request(name, "CartPole-v1", 0, run_dir, assignments, quick=False)
    stopped_at = kill_after_a_checkpoint(run_dir, request.command_line()[2:], 2_000, out=False)
    messages = []
    sweep("CartPole-v1", [0], tmp_path / "sweep", algos=[spec], episodes=2, quick=False,
          log=messages.append)
    assert any("--resume" in message for message in messages), messages
    config = json.loads((run_dir / "config.json").read_text())
    assert config["resumes"][0]["at_step"] == stopped_at and config["train_wall_s"] > 0


def test_a_retraining_resumes_in_its_work_folder(tmp_path, monkeypatch):
    from rlcourse.reproduce import retrain

    argv = ["rlcourse", "train", "reinforce", "--env", "CartPole-v1", "--seed", "0",
            "--total-steps", "6000", "--set", "episodes_per_batch=4", "--set",
            "checkpoint_minutes=0.001", "--out", "notebooks/agents/x"]
    monkeypatch.setattr(retrain, "WORK_DIR", tmp_path / "work")
    work = retrain.work_dir_for(argv)
    stopped_at = kill_after_a_checkpoint(work / "run", [*argv[2:-2]], 2_000)
    outcome = retrain.train_in_temp_dir(argv, work_dir=work)
    assert outcome.returncode == 0, outcome.stderr
    config = json.loads(outcome.files["config.json"])
    assert config["resumes"][0]["at_step"] == stopped_at
    assert not any(name.startswith("resume") for name in outcome.files)
    assert not work.exists()  # installed runs leave no work folder behind
