"""The pieces every trainer shares: RunConfig's settings and checks, the training session, the
callbacks, the algorithm contract and ``train_run``, the one way the CLI and the sweeps train."""

import dataclasses
import signal
import types

import pytest
import torch

from rlcourse.algos.registry import (
    ALGORITHMS,
    ContractError,
    build_config,
    check_contract,
    get_algorithm,
)
from rlcourse.cli import main
from rlcourse.runner import TrainRequest, TrainRequestError, train_run
from rlcourse.runs import EpisodeLog
from rlcourse.training import Callbacks, RunConfig, TrainingSession

COMMON = [f.name for f in dataclasses.fields(RunConfig)]


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_every_algorithm_takes_every_common_setting(name):
    config_type = get_algorithm(name).config_type()
    assert issubclass(config_type, RunConfig)
    assert set(COMMON) <= {f.name for f in dataclasses.fields(config_type)}


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
@pytest.mark.parametrize(("setting", "value", "message"), [
    ("total_steps", -5, "total_steps must be positive (got total_steps=-5)"),
    ("eval_episodes", 0, "eval_episodes must be at least 1 (got eval_episodes=0)"),
    ("torch_threads", 0, "torch_threads must be at least 1 (got torch_threads=0)"),
    ("seed", -1, "seed must be a non-negative integer (got seed=-1)"),
])
def test_every_algorithm_refuses_a_bad_common_setting_in_one_line(name, setting, value,
                                                                  message):
    algorithm = get_algorithm(name)
    env_id = next(iter(algorithm.load().DEFAULTS))
    with pytest.raises(ValueError) as error:
        build_config(algorithm, env_id, {setting: value})
    assert str(error.value) == message


def test_the_command_line_says_what_was_wrong_in_one_line(capsys, tmp_path):
    assert main(["train", "dqn", "--env", "CartPole-v1", "--total-steps", "-5",
                 "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("rlcourse train: error: total_steps must be positive "
                   "(got total_steps=-5)")
    assert not (tmp_path / "r").exists()
    assert main(["train", "a3c", "--env", "CartPole-v1", "--workers", "0",
                 "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("rlcourse train: error: --workers must be at least 1, got 0")


def test_every_registered_algorithm_satisfies_the_contract():
    for algorithm in ALGORITHMS.values():
        check_contract(algorithm.load(), algorithm.config_class)


def test_the_contract_names_what_a_module_lacks():
    @dataclasses.dataclass
    class NotARunConfig:
        env_id: str = "CartPole-v1"

    module = types.ModuleType("rlcourse.algos.broken")
    module.BrokenConfig = NotARunConfig
    module.DEFAULTS = {"CartPole-v1": {"alpha": 1}}
    module.ACTION_SPACES = ("discrete", "pixels")
    module.train = lambda config, callback=None: None
    with pytest.raises(ContractError) as error:
        check_contract(module, "BrokenConfig")
    message = str(error.value)
    for problem in ("BrokenConfig is not a dataclass deriving from RunConfig",
                    "ACTION_SPACES", "train takes (config, callback), expected "
                    "(config, progress, callbacks, ...)", "no function act_fn_from_checkpoint"):
        assert problem in message

    @dataclasses.dataclass
    class GoodConfig(RunConfig):
        alpha: float = 0.1

    module.BrokenConfig = GoodConfig
    module.DEFAULTS = {"CartPole-v1": {"alpha": 1, "beta": 2}}
    with pytest.raises(ContractError, match=r"DEFAULTS\['CartPole-v1'\] sets \['beta'\]"):
        check_contract(module, "BrokenConfig")


class Resource:
    def __init__(self):
        self.closed = False

    def close(self):
        self.closed = True


def test_the_session_closes_what_it_holds_and_restores_threads_even_on_an_error():
    before = torch.get_num_threads()
    resource = Resource()
    config = RunConfig(total_steps=10, torch_threads=1, seed=3)
    with pytest.raises(RuntimeError, match="boom"):
        with TrainingSession("test", config, progress=False) as session:
            session.closing(resource)
            assert torch.get_num_threads() == 1
            first = torch.rand(1)
            raise RuntimeError("boom")
    assert resource.closed and torch.get_num_threads() == before
    with TrainingSession("test", config, progress=False):
        assert torch.rand(1) == first  # seeded on entry


def test_the_session_validates_the_config_on_entry():
    with pytest.raises(ValueError, match="total_steps must be positive"):
        with TrainingSession("test", RunConfig(total_steps=0), progress=False):
            pass
    with pytest.raises(TypeError, match="callbacks must be an rlcourse.training.Callbacks"):
        TrainingSession("test", RunConfig(), callbacks=lambda steps, log: False)


def test_report_hands_only_new_episodes_to_the_callback_and_stops_when_asked():
    calls = []

    def on_episodes(steps, log):
        calls.append((steps, len(log)))
        return len(log) >= 2

    log = EpisodeLog()
    with TrainingSession("test", RunConfig(total_steps=100), progress=False,
                         callbacks=Callbacks(on_episodes=on_episodes)) as session:
        assert not session.report(5, log)  # no episode has finished: no call
        log.add(7, 1.0, 7, 0.0)
        assert not session.report(7, log)
        assert not session.report(9, log)  # nothing new
        log.add(12, 2.0, 5, 0.0)
        assert session.report(12, log)
    assert calls == [(7, 1), (12, 2)]


class Score:
    def __init__(self, mean):
        self.mean, self.std = mean, 0.0


def test_keep_best_evaluates_on_schedule_stops_at_stop_return_and_restores_the_best():
    config = RunConfig(total_steps=100, eval_interval=10, stop_return=3.0)
    scores = iter([1.0, 2.0, 1.5, 3.0])
    state = {"w": 0}
    kept, histories, restored = [], [], []
    callbacks = Callbacks(on_best=lambda steps, checkpoint: kept.append(checkpoint),
                          on_evaluation=histories.append)
    log = EpisodeLog()
    with TrainingSession("test", config, progress=False, callbacks=callbacks) as session:
        session.keep_best(evaluate=lambda: Score(next(scores)), state=lambda: dict(state),
                          checkpoint=lambda steps, kept_state: {"steps": steps, **kept_state})
        stopped_at = None
        for steps in range(5, 100, 5):
            state["w"] = steps
            if session.report(steps, log):
                stopped_at = steps
                break
        session.finish(stopped_at, restore=restored.append)
    outcome = session.outcome()
    assert stopped_at == 40 and [e["steps"] for e in outcome["evaluations"]] == [10, 20, 30, 40]
    assert outcome["selected_step"] == 40 and restored == [{"w": 40}]
    assert kept == [{"steps": 10, "w": 10}, {"steps": 20, "w": 20}, {"steps": 40, "w": 40}]
    assert len(histories) == 4 and outcome["stopped_early_at_step"] is None


def test_ctrl_c_stops_an_untracked_run_at_its_next_episode_and_says_where():
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    log = EpisodeLog()
    try:
        with TrainingSession("test", RunConfig(total_steps=100), progress=False,
                             callbacks=Callbacks(stop_on_interrupt=True)) as session:
            signal.raise_signal(signal.SIGINT)  # handled: no KeyboardInterrupt
            assert not session.report(3, log)  # waits for the episode's end
            log.add(8, 1.0, 8, 0.0)
            assert session.report(8, log)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)
    assert session.outcome()["stopped_early_at_step"] == 8


def test_train_run_trains_with_python_values_and_records_the_command(tmp_path, capsys):
    import json

    request = TrainRequest(algo="reinforce", env_id="CartPole-v1", seed=1, total_steps=1_000,
                           out=tmp_path / "run", assignments=("hidden_sizes=8",),
                           progress=False)
    assert train_run(request) == 0
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["config"]["hidden_sizes"] == [8] and config["config"]["total_steps"] == 1_000
    assert config["command"] == (f"rlcourse train reinforce --env CartPole-v1 --seed 1 --out "
                                 f"{tmp_path / 'run'} --no-progress --total-steps 1000 "
                                 "--set hidden_sizes=8")
    assert config["quick"] is False
    # quick=True cuts the tuned budget to a twentieth (what RLCOURSE_QUICK does on the CLI).
    quick = TrainRequest(algo="reinforce", env_id="CartPole-v1", out=tmp_path / "quick",
                         quick=True, progress=False)
    assert train_run(quick) == 0
    recorded = json.loads((tmp_path / "quick" / "config.json").read_text())
    assert recorded["quick"] is True and recorded["config"]["total_steps"] == 300_000 // 20
    with pytest.raises(TrainRequestError, match="already holds a run"):
        train_run(request)
    with pytest.raises(TrainRequestError, match="unknown hyperparameter 'alpha_x'"):
        train_run(dataclasses.replace(request, assignments=("alpha_x=1",), overwrite=True))


def test_the_sweep_and_the_cli_do_not_import_each_other():
    import ast
    from pathlib import Path

    import rlcourse

    root = Path(rlcourse.__file__).parent

    def imported(path):
        tree = ast.parse(path.read_text())
        names = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
            elif isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
        return names

    for path in (root / "reproduce").glob("*.py"):
        assert "rlcourse.cli" not in imported(path), path
    assert "rlcourse.cli" not in imported(root / "runner.py")


class Stepper:
    def __init__(self):
        self.ready = False

    def ready_to_save(self):
        return self.ready

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


def test_ctrl_c_stops_a_tracked_run_where_its_state_can_be_saved_and_saves_it():
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    saved = []
    stepper = Stepper()
    log = EpisodeLog()
    try:
        callbacks = Callbacks(stop_on_interrupt=True,
                              on_checkpoint=lambda state, memories: saved.append(state))
        with TrainingSession("test", RunConfig(total_steps=100), progress=False,
                             callbacks=callbacks) as session:
            session.track({"stepper": stepper}, values=lambda: {"x": 1})
            signal.raise_signal(signal.SIGINT)
            assert not session.report(3, log)  # a copy waits for its reset: not yet
            stepper.ready = True
            assert session.report(4, log)
            session.finish(4)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert session.outcome()["stopped_early_at_step"] == 4
    assert [state["steps"] for state in saved] == [4] and saved[0]["values"] == {"x": 1}
