"""Checkpoints are atomic and load safely."""

import os

import pytest
import torch

from rlcourse.checkpoints import atomic_write_bytes, load_checkpoint, save_checkpoint


def test_round_trip(tmp_path):
    payload = {"weights": torch.arange(3.0), "spec": {"kind": "categorical", "sizes": [4, 2]}}
    save_checkpoint(tmp_path / "model.pt", payload)
    loaded = load_checkpoint(tmp_path / "model.pt")
    torch.testing.assert_close(loaded["weights"], payload["weights"])
    assert loaded["spec"] == payload["spec"]
    assert os.listdir(tmp_path) == ["model.pt"]  # no temporary file left behind


def test_a_failed_write_keeps_the_old_checkpoint(tmp_path):
    path = tmp_path / "model.pt"
    save_checkpoint(path, {"version": 1})

    class Unpicklable:
        def __reduce__(self):
            raise RuntimeError("cannot save this")

    with pytest.raises(RuntimeError):
        save_checkpoint(path, {"version": 2, "bad": Unpicklable()})
    assert load_checkpoint(path) == {"version": 1}
    assert os.listdir(tmp_path) == ["model.pt"]


class ArbitraryObject:
    """Unpickling this would run code from the file's author: weights_only refuses it."""


def test_unsafe_pickles_are_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"object": ArbitraryObject()}, path)
    with pytest.raises(ValueError, match="not a readable rlcourse checkpoint"):
        load_checkpoint(path)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_checkpoint(tmp_path / "nothing.pt")


def test_atomic_write_bytes_gives_normal_permissions(tmp_path):
    atomic_write_bytes(tmp_path / "a.txt", b"hello")
    assert (tmp_path / "a.txt").read_bytes() == b"hello"
    assert (tmp_path / "a.txt").stat().st_mode & 0o044  # readable by others, as usual


# --- half-precision weights ----------------------------------------------------------------------


def _constant_q_run(run_dir, second_action_value: float, hidden: int = 8):
    """A DQN run directory on CartPole whose Q-values are the constants (1, value) everywhere:
    the greedy policy pushes right when ``value > 1`` and left otherwise."""
    import json

    import gymnasium as gym

    from rlcourse.algos.base import make_checkpoint
    from rlcourse.networks import QNetwork, q_network_spec_for

    spec = q_network_spec_for(gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2), [hidden])
    q_net = QNetwork(spec)
    with torch.no_grad():
        for parameter in q_net.parameters():
            parameter.zero_()
        last_bias = [p for name, p in q_net.named_parameters() if name.endswith("bias")][-1]
        last_bias.copy_(torch.tensor([1.0, second_action_value]))
    run_dir.mkdir()
    save_checkpoint(run_dir / "model.pt",
                    make_checkpoint("dqn", {}, {"q": (spec.to_dict(), q_net.state_dict())}))
    (run_dir / "config.json").write_text(json.dumps({"algo": "dqn", "env_id": "CartPole-v1"}))
    return run_dir


def test_half_precision_weights_halve_the_file_and_load_back_as_float32(tmp_path):
    from rlcourse.checkpoints import with_half_precision_weights

    run = _constant_q_run(tmp_path / "run", 2.0, hidden=256)  # weights outweigh the pickle
    checkpoint = load_checkpoint(run / "model.pt")
    stats = torch.ones(3, dtype=torch.float64)
    halved = with_half_precision_weights({**checkpoint, "stats": stats})
    assert {v.dtype for v in halved["networks"]["q"]["state"].values()} == {torch.float16}
    assert halved["stats"].dtype == torch.float64  # only the networks' float32 weights change
    # a copy: the checkpoint it was made from keeps its float32 weights
    assert {v.dtype for v in checkpoint["networks"]["q"]["state"].values()} == {torch.float32}
    save_checkpoint(tmp_path / "half.pt", halved)
    assert (tmp_path / "half.pt").stat().st_size < 0.75 * (run / "model.pt").stat().st_size
    loaded = load_checkpoint(tmp_path / "half.pt")
    for key, value in loaded["networks"]["q"]["state"].items():
        assert value.dtype == torch.float32
        torch.testing.assert_close(value, checkpoint["networks"]["q"]["state"][key].half().float())
    with pytest.raises(ValueError, match="networks"):
        with_half_precision_weights({"weights": torch.ones(2)})


def test_an_agent_is_halved_only_where_its_test_episodes_stay_the_same(tmp_path):
    import json

    from rlcourse.tools.half_precision import halve_if_unchanged, is_half_precision, main

    # Q = (1, 2): float16 keeps the ordering, so every test episode is the same.
    same = _constant_q_run(tmp_path / "same", 2.0)
    record = halve_if_unchanged(same, episodes=10, command="the command")
    assert record["identical"] and record["dtype"] == "float16"
    assert is_half_precision(same / "model.pt")
    assert json.loads((same / "weights.json").read_text()) == record
    assert record["float16"] == record["float32"]
    assert record["bytes"]["float16"] < record["bytes"]["float32"]

    # Q = (1, 1 + 1e-4): float16 rounds both to 1, a tie that argmax breaks the other way, so
    # the cart is pushed left instead of right and the episodes come out differently.
    flipped = _constant_q_run(tmp_path / "flipped", 1.0001)
    before = (flipped / "model.pt").read_bytes()
    record = halve_if_unchanged(flipped, episodes=10)
    assert not record["identical"] and record["dtype"] == "float32"
    assert (flipped / "model.pt").read_bytes() == before  # the trained agent is untouched
    assert json.loads((flipped / "weights.json").read_text())["dtype"] == "float32"

    # The command line leaves an agent already in half precision alone.
    assert main([str(same), "--episodes", "2"]) == 0
    assert json.loads((same / "weights.json").read_text())["command"] == "the command"
    with pytest.raises(SystemExit):
        main([str(tmp_path / "no-such-run")])
