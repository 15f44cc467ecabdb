"""The algorithm layer's refactors change no result: fixed seeds give the pinned numbers.

The pins (``tests/data/refactor_pins.json``) were written by ``tests/refactor_pins.py`` before
each refactor of the trainers, in a child process whose kernels are held to AVX2 (see that
file). They cover REINFORCE with and without a Gaussian policy; DQN with hard and soft target
updates, Double / Dueling / n-step targets, keep-best evaluation and the pixel memory; A2C and
PPO with keep-best, Gaussian policies and observation and reward normalisation; the four
actor-critic scores; DDPG with Gaussian and Ornstein-Uhlenbeck noise and a critic warm-up; TD3;
and A3C with one worker.
"""

import json

import pytest
from refactor_pins import PINS, RUNS, run_pinned

PINNED = json.loads(PINS.read_text())


@pytest.fixture(scope="module")
def runs():
    return run_pinned(sorted(RUNS))


def test_every_run_is_pinned():
    assert sorted(PINNED) == sorted(RUNS)


@pytest.mark.parametrize("name", sorted(RUNS))
def test_run_reproduces_its_pinned_numbers(runs, name):
    got, want = runs[name], PINNED[name]
    assert got["steps"] == want["steps"]
    assert got["lengths"] == want["lengths"]
    assert got["returns"] == pytest.approx(want["returns"], abs=1e-3)
    assert got["checksum"] == pytest.approx(want["checksum"], rel=1e-6)
