"""`rlcourse reproduce ID --train`: each agent of a table retrained with the command its run
directory recorded, swapped in only when the training succeeds."""

import json
import shlex

import pytest

from rlcourse.algos.a3c_ray import init_ray
from rlcourse.cli import main
from rlcourse.reproduce import comparison, racetrack
from rlcourse.reproduce.retrain import (
    RetrainError,
    earlier_stages,
    in_curriculum_order,
    option_value,
    plan,
    retrain,
    with_out,
)

TINY = "rlcourse train ppo --env CartPole-v1 --total-steps 2000 --out /tmp/elsewhere --no-progress"


def make_run_dir(path, command, algo="ppo", env_id="CartPole-v1"):
    """A stand-in run directory: a config.json recording ``command`` and placeholder files."""
    path.mkdir(parents=True)
    config = {"algo": algo, "env_id": env_id, "seed": 0, "quick": False, "command": command}
    (path / "config.json").write_text(json.dumps(config))
    (path / "model.pt").write_bytes(b"the shipped network")
    (path / "notes.txt").write_text("shipped")
    return path


def snapshot(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def test_with_out_replaces_every_out_and_keeps_its_place():
    assert with_out(["rlcourse", "train", "x", "--out", "a", "--no-progress"], "B") == [
        "rlcourse", "train", "x", "--out", "B", "--no-progress"]
    assert with_out(["rlcourse", "train", "x", "--out=a", "--out", "c"], "B") == [
        "rlcourse", "train", "x", "--out", "B"]
    assert with_out(["rlcourse", "train", "x"], "B")[-2:] == ["--out", "B"]


def test_dry_run_prints_the_recorded_commands_with_out_rewritten(capsys):
    assert main(["reproduce", "racetrack-table-iv", "--train", "--dry-run"]) == 0
    out = capsys.readouterr().out
    for algo in ("ppo", "ddpg", "a3c"):  # every row of Table IV is shipped
        run_dir = racetrack.shipped_run(algo)
        recorded = json.loads((run_dir / "config.json").read_text())["command"]
        assert shlex.join(with_out(shlex.split(recorded), run_dir)) in out.splitlines()
        assert any(option_value(shlex.split(line), "--out") == str(run_dir)
                   for line in out.splitlines() if line.startswith("rlcourse train"))
    assert "/tmp/runs/" not in out and "skipping" not in out

    assert main(["reproduce", "comparison-table-1", "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for run_dir in comparison.agent_dirs():  # Table 1's agents not trained yet say so
        if not (run_dir / "config.json").exists():
            assert any(line.startswith(f"# skipping {run_dir.name}: not shipped")
                       for line in lines)
    # a curriculum's stage shipped without its network is retrained like any other
    stage1 = comparison.shipped_run("dqn", "flappy-bird").with_name(
        "dqn-FlappyBirdPixels-v0-stage1")
    assert not (stage1 / "model.pt").exists()
    assert any(line.endswith(f"--out {stage1}") for line in lines)
    a3c = next(line for line in lines if line.startswith("rlcourse train a3c --env LunarLander"))
    assert f"--out {comparison.shipped_run('a3c', 'lunar-lander')} " in a3c
    dqn = next(line for line in lines if line.startswith("rlcourse train dqn --env LunarLander"))
    assert dqn.endswith(f"--out {comparison.shipped_run('dqn', 'lunar-lander')}")


def test_a_run_directory_without_a_command_is_skipped_with_the_reason(tmp_path):
    run_dir = make_run_dir(tmp_path / "old-run", None)
    skipped = plan(run_dir)
    assert skipped.argv is None
    assert skipped.skip_reason.startswith("its config.json records no command")


def test_plan_rejects_a_command_that_is_not_rlcourse_train(tmp_path):
    make_run_dir(tmp_path / "x", "rm -rf /")
    with pytest.raises(RetrainError, match="x: the recorded command 'rm -rf /' is not an "
                                           "`rlcourse train"):
        plan(tmp_path / "x")


def test_a_retrain_replaces_the_run_directory(tmp_path, capsys):
    run_dir = make_run_dir(tmp_path / "agents" / "ppo-CartPole-v1", TINY)
    assert retrain([run_dir, tmp_path / "agents" / "absent"], progress=False) == 0
    assert "skipping absent: not shipped" in capsys.readouterr().err
    assert not (run_dir / "notes.txt").exists()  # the whole folder is the new run's
    config = json.loads((run_dir / "config.json").read_text())
    assert config["config"]["total_steps"] == 2000 and "train_wall_s" in config
    assert config["command"] == TINY.replace("/tmp/elsewhere", str(run_dir))
    # the shipped agents' form: logs gzipped (python -m rlcourse.tools.compress_logs)
    names = {p.name for p in run_dir.iterdir()}
    assert {"metrics.csv.gz", "model.pt", "curve.png"} <= names and "metrics.csv" not in names
    assert [p.name for p in run_dir.parent.iterdir()] == ["ppo-CartPole-v1"]  # no leftovers


def test_a_failed_retrain_keeps_the_shipped_agent_and_exits_non_zero(tmp_path, monkeypatch,
                                                                    capsys):
    agents = tmp_path / "agents"
    monkeypatch.setattr(racetrack, "AGENTS_DIR", agents)
    run_dir = make_run_dir(agents / "ppo-LapRacetrack-v0",
                           TINY.replace("--no-progress", "--set no_such_setting=1"))
    before = snapshot(agents)
    assert main(["reproduce", "racetrack-table-iv", "--train"]) == 1
    err = capsys.readouterr().err
    assert "retraining ppo-LapRacetrack-v0 failed with exit code 2" in err
    assert "unknown hyperparameter 'no_such_setting'" in err
    assert "the table was not built" in err
    assert snapshot(agents) == before and [p.name for p in agents.iterdir()] == [run_dir.name]


@pytest.fixture
def local_ray():
    ray = pytest.importorskip("ray", reason="the distributed extra: pip install -e "
                                            "'.[distributed]'")
    init_ray(num_cpus=1)
    yield ray
    ray.shutdown()


def test_ray_backend_retrains_as_a_ray_task(local_ray, tmp_path, capsys):
    run_dir = make_run_dir(tmp_path / "agents" / "ppo-CartPole-v1", TINY)
    assert retrain([run_dir], backend="ray", progress=False) == 0
    config = json.loads((run_dir / "config.json").read_text())
    assert config["config"]["total_steps"] == 2000 and not (run_dir / "notes.txt").exists()
    assert local_ray.is_initialized()  # the caller's Ray instance is left running

    too_big = make_run_dir(tmp_path / "agents" / "a3c-CartPole-v1",
                           "rlcourse train a3c --env CartPole-v1 --workers 2 --out x")
    with pytest.raises(RetrainError, match="a3c-CartPole-v1 asks for 2 CPUs .* has 1"):
        retrain([too_big], backend="ray", progress=False)


TINY_DQN = ("rlcourse train dqn --env CartPole-v1 --total-steps 600 --set learning_starts=200 "
            "--set eval_interval=0 --out /tmp/elsewhere --no-progress")


@pytest.mark.parametrize("backend", ["processes", "ray"])
def test_a_curriculums_later_stage_is_retrained_from_the_new_earlier_stage(tmp_path, backend,
                                                                          request):
    if backend == "ray":
        request.getfixturevalue("local_ray")  # one CPU: tasks run in the order submitted
    agents = tmp_path / "agents"
    # The shipped first stage's model.pt is a placeholder, so a second stage started before
    # the first is retrained fails with an init_from error.
    first = make_run_dir(agents / "dqn-CartPole-v1", TINY_DQN, "dqn")
    second = make_run_dir(agents / "dqn-CartPole-v1-stage2",
                          TINY_DQN.replace("--out", f"--set init_from={first} --out"), "dqn")
    jobs = [plan(second), plan(first)]
    assert jobs[0].starts_from == first.resolve() and jobs[1].starts_from is None
    assert [job.name for job in in_curriculum_order(jobs)] == [first.name, second.name]

    assert retrain([second, first], backend=backend, progress=False) == 0
    for run_dir in (first, second):
        config = json.loads((run_dir / "config.json").read_text())
        assert config["config"]["total_steps"] == 600 and "train_wall_s" in config
    assert json.loads((second / "config.json").read_text())["config"]["init_from"] == str(first)


def test_table_1_retrains_a_curriculums_earlier_stages_first(tmp_path, monkeypatch):
    agents = tmp_path / "agents"
    monkeypatch.setattr(comparison, "AGENTS_DIR", agents)
    stage1 = make_run_dir(agents / "dqn-FlappyBirdPixels-v0-stage1", TINY_DQN, "dqn")
    make_run_dir(agents / "dqn-FlappyBirdPixels-v0",
                 TINY_DQN.replace("--out", f"--set init_from={stage1}/model.pt --out"), "dqn")
    assert earlier_stages(agents / "dqn-FlappyBirdPixels-v0") == [stage1.resolve()]
    names = [path.name for path in comparison.agent_dirs()]
    assert names[:3] == [stage1.name, "dqn-FlappyBirdPixels-v0", "dqn-LunarLander-v3"]
    assert len(names) == len(set(names)) == 1 + sum(map(len, comparison.ENVIRONMENTS.values()))


def test_runs_that_start_from_one_another_in_a_cycle_are_refused(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    make_run_dir(a, TINY_DQN.replace("--out", f"--set init_from={b} --out"), "dqn")
    make_run_dir(b, TINY_DQN.replace("--out", f"--set init_from={a}/model.pt --out"), "dqn")
    with pytest.raises(RetrainError, match="start from one another in a cycle.*: a, b"):
        retrain([a, b], dry_run=True)
    own = tmp_path / "own"  # a run that continues its own agent is not a cycle
    make_run_dir(own, TINY_DQN.replace("--out", f"--set init_from={own} --out"), "dqn")
    assert retrain([own], dry_run=True) == 0 and "init_from=" in capsys.readouterr().out


def test_cli_train_retrains_then_builds_the_table(tmp_path, monkeypatch, capsys):
    agents = tmp_path / "agents"
    monkeypatch.setattr(comparison, "AGENTS_DIR", agents)
    command = ("rlcourse train dqn --env LunarLander-v3 --total-steps 1000 --set "
               "learning_starts=200 --out /tmp/somewhere --no-progress")
    run_dir = make_run_dir(agents / "dqn-LunarLander-v3", command, "dqn", "LunarLander-v3")
    assert main(["reproduce", "comparison-table-1", "--train", "--quick", "--json"]) == 0
    captured = capsys.readouterr()
    assert "retrained dqn-LunarLander-v3" in captured.err
    assert "skipping a3c-LunarLander-v3: not shipped" in captured.err
    table = json.loads(captured.out)  # stdout holds only the table
    assert table["dqn"]["lunar-lander"]["episodes"] == 5 and table["a3c"]["lunar-lander"] is None
    assert json.loads((run_dir / "config.json").read_text())["config"]["total_steps"] == 1000
