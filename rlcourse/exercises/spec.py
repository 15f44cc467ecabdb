"""What an exercise is, for the check cells students run and for the instructor's grader.

An exercise names the function a student writes, the reference implementation in the package,
fixed cases (the visible check, edge cases included) and a generator of fresh cases (the
grader draws them at grading time). Inputs and outputs cross process boundaries as plain data
(JSON: numbers, strings, lists, dicts), so the grader can run student code in a sandbox and
compare the results in its own process.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

Plain = Any  # JSON-compatible data


@dataclass(frozen=True)
class Case:
    """One test case: the inputs (plain data), a short name, and the hint shown on failure.

    ``group`` names what the case tests (``"terminated vs truncated"``, say): the grader scores
    groups, not cases, so ten cases of one edge case weigh what one does
    (``rlcourse.grading.scoring``). Empty: the case is a group of its own (its ``name``).
    """

    name: str
    inputs: dict[str, Plain]
    hint: str = ""
    group: str = ""

    @property
    def group_key(self) -> str:
        """The group the grader counts this case in: ``group``, else ``name``."""
        return self.group or self.name


COMPUTED, LOGGED = "computed", "logged"


@dataclass(frozen=True)
class Diagnosis:
    """What a ``compare`` may return instead of a plain message, to say which part is wrong.

    ``part="logged"``: only what the update logs (its returned metrics) is wrong, what it
    computes (the step, the parameters) is right; a plain ``str`` is ``part="computed"``. The
    grader charges a logged-only failure against the exercise's ``logged_share`` only.
    """

    message: str
    part: str = COMPUTED

    def __post_init__(self) -> None:
        if self.part not in (COMPUTED, LOGGED):
            raise ValueError(f"part must be {COMPUTED!r} or {LOGGED!r}, got {self.part!r}")

    def __str__(self) -> str:
        return self.message


def diagnosis_parts(diagnosis: str | Diagnosis | None) -> tuple[str | None, str]:
    """``(message or None, part)`` of what a ``compare`` returned."""
    if diagnosis is None:
        return None, COMPUTED
    if isinstance(diagnosis, Diagnosis):
        return diagnosis.message, diagnosis.part
    return str(diagnosis), COMPUTED


MAX_LOGGED_SHARE = 1 / 3


@dataclass(frozen=True)
class Exercise:
    """An exercise of a lesson.

    Attributes:
        name: the function the student defines; also the nbgrader ``grade_id`` of its
            solution cell (the check cell's is ``check_<name>``).
        lesson: the notebook stem, e.g. ``"02_reinforce"``.
        reference: the package's implementation, the single source of truth.
        call: ``call(fn, inputs) -> plain output``: builds the arguments from plain inputs,
            calls ``fn`` and turns what it returns (and any gradients) into plain data.
        compare: ``compare(case, expected, got) -> None`` when they agree, else the diagnosis:
            a ``str`` (what it computes is wrong), or ``Diagnosis(message, part="logged")``
            when only what it logs is wrong.
        cases: the fixed cases of the visible check.
        random_cases: ``random_cases(rng)``: fresh cases drawn when grading.
        logged_share: the share of the points that what the function logs is worth (an
            update's returned metrics), at most ``MAX_LOGGED_SHARE``; 0: no logged part (a
            ``Diagnosis(part="logged")`` then counts as a wrong computation).
        graded_with: the building blocks (other exercises of the lesson, by name) that this
            one calls. The grader runs it with the package's reference implementations bound
            to those names in the student's notebook, so a mistake in a building block is
            charged once, on the building block's own exercise; the visible check cell still
            runs the student's own pieces.
    """

    name: str
    lesson: str
    reference: Callable[..., Any]
    call: Callable[[Callable[..., Any], dict[str, Plain]], Plain]
    compare: Callable[[Case, Plain, Plain], str | Diagnosis | None]
    cases: Callable[[], list[Case]]
    random_cases: Callable[[np.random.Generator], list[Case]]
    logged_share: float = 0.0
    graded_with: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not 0 <= self.logged_share <= MAX_LOGGED_SHARE + 1e-12:
            raise ValueError(f"{self.name}: logged_share must lie in [0, 1/3], got "
                             f"{self.logged_share}")


class WrongOutput(Exception):
    """Raised by a ``call`` when the student's function returned something of the wrong kind."""


def tensor_to_plain(value: Any, what: str = "the result") -> dict[str, Plain]:
    """A tensor (or array) as ``{"shape", "dtype", "values"}``; ``WrongOutput`` otherwise."""
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(value)
    if not isinstance(value, torch.Tensor):
        raise WrongOutput(f"{what} should be a torch.Tensor, got {type(value).__name__}")
    value = value.detach()
    if value.is_complex():
        raise WrongOutput(f"{what} should be real-valued, got dtype {value.dtype}")
    return {"shape": list(value.shape), "dtype": str(value.dtype).replace("torch.", ""),
            "values": value.double().tolist()}


def describe_inputs(inputs: dict[str, Plain]) -> str:
    """``rewards=[1.0, 1.0], gamma=0.9`` for the failure message."""
    return ", ".join(f"{key}={_short(value)}" for key, value in inputs.items())


def _short(value: Plain) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def compare_tensors(expected: dict[str, Plain], got: dict[str, Plain], label: Callable[[int], str],
                    atol: float = 1e-4, rtol: float = 1e-4, check_dtype: bool = True) -> str | None:
    """Compare two ``tensor_to_plain`` results; the first difference as a sentence, else None.

    ``label(i)`` names element ``i`` of the flattened tensor (``G_2`` for returns, say).
    """
    if got["shape"] != expected["shape"]:
        return (f"the shape should be {tuple(expected['shape'])}, you returned shape "
                f"{tuple(got['shape'])}")
    if check_dtype and got["dtype"] != expected["dtype"]:
        return f"the dtype should be {expected['dtype']}, you returned {got['dtype']}"
    want = np.asarray(expected["values"], dtype=float).reshape(-1)
    have = np.asarray(got["values"], dtype=float).reshape(-1)
    for i, (w, h) in enumerate(zip(want, have, strict=True)):  # the shapes are equal here
        close = math.isclose(w, h, rel_tol=rtol, abs_tol=atol)
        if not (close or (math.isnan(w) and math.isnan(h))):
            return f"{label(i)} should be {_fmt(w)}, you returned {_fmt(h)}"
    return None


def compare_scalars(name: str, expected: float, got: float, atol: float = 1e-4,
                    rtol: float = 1e-4) -> str | None:
    """None when ``got`` is close to ``expected``, else ``"<name> should be x, you returned y"``."""
    if math.isclose(expected, got, rel_tol=rtol, abs_tol=atol):
        return None
    return f"{name} should be {_fmt(expected)}, you returned {_fmt(got)}"
