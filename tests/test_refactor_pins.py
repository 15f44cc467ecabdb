"""The algorithm layer's refactors change no result: fixed seeds give the pinned numbers.

The pins (``tests/data/refactor_pins.json``, and the AVX2 machines' file beside it: see
``tests/refactor_pins.py``) were written by ``tests/refactor_pins.py`` on the
code before the shared trainer pieces (``rlcourse.training``) were split out of ``dqn.py``.
They cover REINFORCE with and without a Gaussian policy, DQN with hard and soft target
updates, Double / Dueling / n-step targets, keep-best evaluation and the pixel memory.
"""

import json

import pytest
from refactor_pins import PINS, RUNS, run

PINNED = json.loads(PINS.read_text())


@pytest.mark.parametrize("name", sorted(RUNS))
def test_run_reproduces_its_pinned_numbers(name):
    got = run(name)
    want = PINNED[name]
    assert got["steps"] == want["steps"]
    assert got["lengths"] == want["lengths"]
    assert got["returns"] == pytest.approx(want["returns"], abs=1e-3)
    assert got["checksum"] == pytest.approx(want["checksum"], rel=1e-6)
