"""The exercise harness shared by the lessons: comparison helpers and the whole-update checks.

A whole-update exercise (DQN's update in lesson 03, the A2C update in 05, the A3C worker's
update in 06, DDPG/TD3's in 07, PPO's minibatch epochs in 08; lesson 02's REINFORCE iteration
is one too) is checked by running the student's update and the reference on identical copies
of the same networks, optimisers and batches, built from the same seeds. The lesson's ``call``
builds them (``seeded_rollouts``, ``SeededReplay``; ``actor_critic_updates`` runs a whole A2C or
PPO case), calls the update (``run_update``: warnings silenced, every optimiser step's gradient
recorded by a ``StepRecorder``), checks the kind of what it returns (``require_metrics``,
``require_keys``, ``as_number``, ``all_finite``) and hands back plain data: per update the
metrics, the step count and gradients, and the final parameters.

The lesson's ``compare`` walks the updates in order (``compare_updates``, ``compare_run``):
step counts (``step_count``), gradients (``same_grads``), metrics (``same_metrics``,
``metrics_differ``), then the final parameters (``final_parameters``), and explains the first
difference: by the typical slip whose rerun reproduces the student's record (``first_slip``),
by the gradient itself (``diagnose_gradient``, ``diagnose_rollout_update``), or by a checklist
(``check_in_order``). The helpers above them compare numbers (``close``, ``first_difference``,
``scale_of``, ``flat``) and explain a wrong value by the mistake that gives it.

What is a lesson's own stays in its module: its cases, its typical mistakes and their
explanations, its reference. The tolerances and the messages are those the checks have always
used.
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

import numpy as np
import torch

from rlcourse.algos.a2c import collect_rollout
from rlcourse.envs.vector import make_vector_env
from rlcourse.exercises.spec import Case, WrongOutput, compare_tensors
from rlcourse.networks import ActorCritic, ActorCriticSpec, policy_spec_for
from rlcourse.replay import ReplaySample
from rlcourse.seeding import seed_everything
from rlcourse.training import VectorStepper

_T = TypeVar("_T")
_R = TypeVar("_R")

# --- comparing numbers ----------------------------------------------------------------------------

def close(got: Any, want: Any, rtol: float = 1e-3, atol: float | None = None,
          equal_nan: bool = False) -> bool:
    """Whether ``got`` is ``want`` within tolerance: ``|got - want| <= atol + rtol |want|``
    element by element, and of the same shape.

    The default ``atol`` scales with ``want``: ``1e-6 + 1e-4 max |want|``, so that gradients and
    parameters of any size compare alike.
    """
    got_a, want_a = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    if got_a.shape != want_a.shape:
        return False
    if atol is None:
        scale = float(np.abs(want_a).max()) if want_a.size else 0.0
        atol = 1e-6 + 1e-4 * scale
    return bool(np.allclose(got_a, want_a, rtol=rtol, atol=atol, equal_nan=equal_nan))


def first_difference(got: Any, want: Any, name: str) -> str:
    """Where ``got`` and ``want`` differ most: ``name[i] should be w, yours was g``."""
    got_a, want_a = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    index = int(np.argmax(np.abs(got_a - want_a)))
    return f"{name}[{index}] should be {want_a[index]:.4g}, yours was {got_a[index]:.4g}"


def scale_of(got: Any, want: Any) -> float | None:
    """``c`` when ``got`` is ``c * want`` (within tolerance), else None."""
    got_a, want_a = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    norm = float(want_a @ want_a)
    if got_a.shape != want_a.shape or norm == 0:
        return None
    c = float(got_a @ want_a) / norm
    return c if close(got_a.tolist(), (c * want_a).tolist()) else None


def is_negated(got: Any, want: Any) -> bool:
    """Whether ``got`` is ``-want`` (a loss of the wrong sign gives such a gradient)."""
    scale = scale_of(got, want)
    return scale is not None and math.isclose(scale, -1.0, rel_tol=1e-2)


def flat(tensors: Iterable[torch.Tensor]) -> list[float]:
    """The tensors (parameters, gradients) one after the other, as one list of floats."""
    parts = [t.detach().reshape(-1).double() for t in tensors]
    return torch.cat(parts).tolist() if parts else []


def flat_grads(parameters: Iterable[torch.Tensor]) -> list[float]:
    """The parameters' gradients as ``flat`` gives them, zeros where ``.grad`` is None."""
    return flat([p.grad if p.grad is not None else torch.zeros_like(p) for p in parameters])


def gradient_difference(expected: dict, got: dict, what: str, atol: float,
                        advice: str) -> str | None:
    """None when two gradients (``tensor_to_plain`` results) of a loss whose value is right
    agree (``rtol`` 1e-4), else ``<what> differs from the reference (<first difference>): the
    loss has the right value but not the right dependence on the inputs; <advice>``."""
    want = np.asarray(expected["values"], dtype=float).reshape(-1)
    have = np.asarray(got["values"], dtype=float).reshape(-1)
    if want.shape != have.shape or not np.allclose(want, have, rtol=1e-4, atol=atol):
        return (f"{what} differs from the reference "
                f"({first_difference(have.tolist(), want.tolist(), what)}): the loss has the "
                f"right value but not the right dependence on the inputs; {advice}")
    return None


# --- explaining a wrong value by the mistake that gives it ----------------------------------------

def with_hint(message: str | None, hint: str) -> str | None:
    """A value's diagnosis followed by the case's hint (shown only for wrong values)."""
    if message is None or not hint:
        return message
    return f"{message}\n  hint:   {hint}"


def matching_mistake(expected: np.ndarray, got: np.ndarray,
                     mistakes: list[tuple[np.ndarray, str]]) -> str | None:
    """The explanation of the first mistake that reproduces ``got`` (and changes the answer)."""
    for wrong, explanation in mistakes:
        wrong = np.asarray(wrong, dtype=float)
        if wrong.shape != expected.shape:
            continue
        if not np.allclose(wrong, expected, atol=1e-4) and np.allclose(wrong, got, atol=1e-4):
            return explanation
    return None


def diagnose_values(expected: dict, got: dict, label: Callable[[int], str], hint: str,
                    mistakes: list[tuple[np.ndarray, str]]) -> str | None:
    """Shape and dtype first (no hint), then the values, explained by a matching mistake."""
    structural = compare_tensors(expected, got, label, atol=math.inf, rtol=math.inf)
    if structural is not None:
        return structural
    message = compare_tensors(expected, got, label)
    if message is None:
        return None
    explanation = matching_mistake(np.asarray(expected["values"], dtype=float),
                                   np.asarray(got["values"], dtype=float), mistakes)
    return f"{message}: {explanation}" if explanation else with_hint(message, hint)


def diagnose_scalar(message: str | None, expected: float, got: float,
                    mistakes: Callable[[], Iterable[tuple[float, str]]], hint: str) -> str | None:
    """A wrong scalar's ``message`` (None: it is right) followed by the explanation of the first
    of ``mistakes()`` (``(value, explanation)``) whose value is ``got`` and not ``expected``, or
    else by the ``hint``."""
    if message is None:
        return None
    for value, explanation in mistakes():
        if (not math.isclose(value, expected, abs_tol=1e-4)
                and math.isclose(value, got, rel_tol=1e-4, abs_tol=1e-4)):
            return f"{message} ({explanation})"
    return with_hint(message, hint)


# --- the cases of a whole update ------------------------------------------------------------------

def update_case(name: str, defaults: Mapping[str, Any], config: Mapping[str, Any],
                hint: str = "", **inputs: Any) -> Case:
    """A whole-update case: ``inputs`` in the order given, then ``"config"``, the lesson's
    ``defaults`` (a fresh copy: no two cases share a list) with ``config`` over them."""
    return Case(name, {**inputs, "config": {**copy.deepcopy(dict(defaults)), **config}}, hint)


def case_builder(defaults: Mapping[str, Any], **fields: Any) -> Callable[..., Case]:
    """A lesson's builder of whole-update cases, ``build(name, seed, **settings)``: the
    ``update_case`` with inputs ``seed`` and then ``fields`` (each keyword of ``fields``, say
    ``time_limit=500``, is an input with that default), and every other setting in
    ``"config"``, over the lesson's ``defaults``."""
    def build(name: str, seed: int, **settings: Any) -> Case:
        inputs = {key: settings.pop(key, value) for key, value in fields.items()}
        return update_case(name, defaults, settings, seed=seed, **inputs)
    return build


# --- running a whole update -----------------------------------------------------------------------

class StepRecorder:
    """Records every step of an optimiser: the gradient of ``parameters`` it stepped with
    (``grads``, flat, zeros where ``.grad`` is None) and how many of them had no gradient
    (``missing``), read in a hook that runs just before the step.

    Use it as a context manager around the student's update (the hook is removed on leaving);
    without ``parameters`` it only counts the steps, and without an optimiser (a lesson's
    optional one) it records nothing.
    """

    def __init__(self, optimizer: torch.optim.Optimizer | None,
                 parameters: Iterable[torch.Tensor] | None = None) -> None:
        self.parameters = None if parameters is None else list(parameters)
        self.steps = 0
        self.grads: list[list[float]] = []
        self.missing: list[int] = []
        self._handle = (None if optimizer is None
                        else optimizer.register_step_pre_hook(self._record))

    def _record(self, optimizer: torch.optim.Optimizer, args: Any, kwargs: Any) -> None:
        self.steps += 1
        if self.parameters is not None:
            self.missing.append(sum(p.grad is None for p in self.parameters))
            self.grads.append(flat_grads(self.parameters))

    @property
    def last_grad(self) -> list[float]:
        """The gradient of the last step (``[]`` before the first)."""
        return self.grads[-1] if self.grads else []

    @property
    def last_missing(self) -> int:
        """How many parameters had no gradient at the last step (0 before the first)."""
        return self.missing[-1] if self.missing else 0

    def clear(self) -> None:
        """Forget the steps so far (before the next update)."""
        self.steps = 0
        self.grads = []
        self.missing = []

    def remove(self) -> None:
        """Stop recording: remove the optimiser's hook."""
        if self._handle is not None:
            self._handle.remove()
            self._handle = None

    def __enter__(self) -> StepRecorder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.remove()


@contextmanager
def seeded_rollouts(env_id: str, config: Any, seed: int, time_limit: int,
                    num_envs: int) -> Iterator[tuple[Any, VectorStepper, ActorCriticSpec]]:
    """``(envs, stepper, spec)`` as the actor-critic trainers build them from ``seed``: the
    torch, numpy and Python generators seeded, a vector env of ``num_envs`` copies of
    ``env_id`` cut at ``time_limit`` steps, its stepper, and the actor-critic spec of
    ``config`` (``hidden_sizes``, ``activation``, ``shared_trunk``, ``value_hidden_sizes``);
    the environments are closed on leaving."""
    seed_everything(seed)
    envs = make_vector_env(env_id, num_envs, {"max_episode_steps": time_limit})
    stepper = VectorStepper(envs, seed, obs_dtype=np.float32)
    try:
        spec = ActorCriticSpec(policy_spec_for(envs.single_observation_space,
                                               envs.single_action_space, config.hidden_sizes,
                                               config.activation),
                               config.shared_trunk, list(config.value_hidden_sizes))
        yield envs, stepper, spec
    finally:
        stepper.close()


class SeededReplay:
    """A replay memory holding ``transitions`` whose ``sample`` draws uniformly, with
    replacement, from its own generator seeded with ``seed``, like ``ReplayBuffer.sample``; the
    batch sizes asked for are kept in ``requests``.

    It does not call ``sample_minibatch``: while grading, the exercises' references (that one
    included) are disabled in the student's process, and this memory must work there."""

    FIELDS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated", "n_steps")

    def __init__(self, transitions: ReplaySample, seed: int) -> None:
        self.transitions = transitions
        self.rng = np.random.default_rng(seed)
        self.requests: list[int] = []

    def __len__(self) -> int:
        return len(self.transitions.rewards)

    def sample(self, batch_size: int) -> ReplaySample:
        """``batch_size`` transitions drawn uniformly with replacement."""
        self.requests.append(int(batch_size))
        index = torch.from_numpy(self.rng.integers(0, len(self), size=batch_size))
        return ReplaySample(**{name: getattr(self.transitions, name)[index]
                               for name in self.FIELDS})


def quietly(fn: Callable[..., _T], *args: Any) -> _T:
    """``fn(*args)`` with ``UserWarning`` silenced: the explained variance of a tiny rollout is
    NaN (and torch warns about it), which is not the student's concern in a check."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return fn(*args)


def require_metrics(metrics: Any, name: str, why: str = "the trainer logs it") -> dict:
    """``metrics`` when it is a dict, else ``WrongOutput``: ``<name> should return a dict of
    metrics (<why>), got <type>``."""
    if not isinstance(metrics, dict):
        raise WrongOutput(f"{name} should return a dict of metrics ({why}), got "
                          f"{type(metrics).__name__}")
    return metrics


def require_keys(metrics: dict, keys: Sequence[str], held: str) -> None:
    """``WrongOutput`` when a key is missing: ``the metrics should hold <held>; yours lack
    '<key>'``."""
    missing = [key for key in keys if key not in metrics]
    if missing:
        raise WrongOutput(f"the metrics should hold {held}; yours lack {missing[0]!r}")


def as_number(value: Any, what: str) -> float:
    """``value`` (a Python or numpy number, or a one-element tensor) as a float; otherwise
    ``WrongOutput``: ``<what> should be a number (a float), got <type>``."""
    if isinstance(value, torch.Tensor) and value.numel() == 1:
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise WrongOutput(f"{what} should be a number (a float), got {type(value).__name__}")
    return float(value)


def all_finite(parameters: Iterable[torch.Tensor]) -> bool:
    """Whether no parameter holds NaN or inf."""
    return all(bool(torch.isfinite(p).all()) for p in parameters)


def run_update(fn: Callable[..., Any], args: Sequence[Any],
               optimizer: torch.optim.Optimizer | None, parameters: Iterable[torch.Tensor],
               name: str, why: str = "the trainer logs it") -> tuple[dict, StepRecorder]:
    """Call the student's update ``fn(*args)`` ``quietly`` while a ``StepRecorder`` watches
    ``optimizer`` step ``parameters``; the metrics it returns (``require_metrics``) and the
    record."""
    with StepRecorder(optimizer, parameters) as record:
        metrics = quietly(fn, *args)
    return require_metrics(metrics, name, why), record


def actor_critic_updates(fn: Callable[..., Any], inputs: dict, config: Any, env_id: str,
                         optimizer_for: Callable[[torch.nn.Module], torch.optim.Optimizer],
                         name: str, describe: Callable[..., dict],
                         alter: Callable[[Any], Any] | None = None) -> dict:
    """Run the student's ``fn(model, optimizer, rollout, config)`` on ``inputs["updates"]``
    rollouts, as the A2C and PPO trainers do: ``seeded_rollouts`` from ``inputs["seed"]`` and
    ``inputs["time_limit"]``, an ``ActorCritic`` and its ``optimizer_for(model)``, and
    ``collect_rollout`` of ``config.n_steps`` steps of ``config.num_envs`` environments.

    ``alter`` changes each rollout before ``fn`` sees it (a lesson's typical slips);
    ``describe(index, rollout, metrics, record, model)`` gives the plain record of update
    ``index`` (and may raise ``WrongOutput``). Returns ``{"updates": [records], "parameters":
    the final parameters}``.
    """
    with seeded_rollouts(env_id, config, inputs["seed"], inputs["time_limit"],
                         config.num_envs) as (envs, stepper, spec):
        model = ActorCritic(spec)
        optimizer = optimizer_for(model)
        updates = []
        for index in range(inputs["updates"]):
            rollout = collect_rollout(stepper, model, config.n_steps, envs.single_action_space)
            metrics, record = run_update(fn, (model, optimizer, alter(rollout) if alter
                                              else rollout, config),
                                         optimizer, model.parameters(), name)
            updates.append(describe(index, rollout, metrics, record, model))
    return {"updates": updates, "parameters": flat(model.parameters())}


# --- comparing two runs ---------------------------------------------------------------------------

def same_grads(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> bool:
    """Whether two records of optimiser steps have as many steps and ``close`` gradients."""
    return len(a) == len(b) and all(close(g, h) for g, h in zip(a, b, strict=True))


def same_metrics(a: Mapping[str, float], b: Mapping[str, float], keys: Iterable[str],
                 rtol: float, atol: float) -> bool:
    """Whether the metrics ``keys`` of two updates agree within ``rtol`` and ``atol``."""
    return all(math.isclose(a[k], b[k], rel_tol=rtol, abs_tol=atol) for k in keys)


def compare_updates(expected: dict, got: dict, check: Callable[[int, dict, dict], str | None],
                    key: str = "updates") -> str | None:
    """The first message ``check(index, want, have)`` gives, update by update in order (the
    records under ``key``); None when every update agrees."""
    for index, (want, have) in enumerate(zip(expected[key], got[key], strict=True)):
        message = check(index, want, have)
        if message is not None:
            return message
    return None


def compare_run(expected: dict, got: dict, check: Callable[[int, dict, dict], str | None],
                final: str, diagnose: Callable[[int], str] | None = None) -> str | None:
    """``compare_updates`` with the lesson's ``check``, followed in each update, when
    ``diagnose`` is given, by the gradient of its optimiser step (``"grad"``):
    ``diagnose(index)`` where it is not the reference's; then the final parameters
    (``"parameters"``, named ``theta``): ``final`` formatted with ``{difference}``."""
    def check_update(index: int, want: dict, have: dict) -> str | None:
        message = check(index, want, have)
        if message is None and diagnose is not None and not close(have["grad"], want["grad"]):
            return diagnose(index)
        return message

    return (compare_updates(expected, got, check_update)
            or final_parameters(expected, got, [("parameters", "theta")], final))


def step_count(where: str, optimizer: str, count: int, rule: str) -> str:
    """``<where>: <optimizer>.step() was called <count> times; <rule>``."""
    return f"{where}: {optimizer}.step() was called {count} times; {rule}"


def metrics_differ(want: Mapping[str, float], have: Mapping[str, float],
                   meanings: Iterable[tuple[str, str]], rtol: float, atol: float,
                   digits: int) -> str | None:
    """The first metric of ``meanings`` (``(key, what it is)``, keys ``want`` lacks skipped)
    that differs: ``metrics['<key>'] should be w, you returned h: it is <what>``."""
    for key, what in meanings:
        if key in want and not math.isclose(want[key], have[key], rel_tol=rtol, abs_tol=atol):
            return (f"metrics[{key!r}] should be {want[key]:.{digits}g}, you returned "
                    f"{have[key]:.{digits}g}: it is {what}")
    return None


def final_parameters(expected: dict, got: dict, names: Iterable[tuple[str, str]],
                     describe: str | Callable[[str, str], str]) -> str | None:
    """For the first record of ``names`` (``(key, symbol)``) whose final parameters are not
    ``close``: ``describe(key, first difference)``, or ``describe`` formatted with
    ``{difference}``; None when all agree."""
    for key, symbol in names:
        if not close(got[key], expected[key]):
            difference = first_difference(got[key], expected[key], symbol)
            if isinstance(describe, str):
                return describe.format(difference=difference)
            return describe(key, difference)
    return None


# --- explaining the first difference --------------------------------------------------------------

def first_slip(slips: Iterable[tuple[_T, str]], run: Callable[[_T], _R],
               matches: Callable[[_R], bool], differs: Callable[[_R], bool] | None = None,
               skip: tuple[type[BaseException], ...] = ()) -> str | None:
    """The explanation of the first slip whose run (``run(slip)``: the reference with that
    slip, on the student's case) ``differs`` from the reference's and ``matches`` the
    student's; a run that raises one of ``skip`` is passed over."""
    for slip, explanation in slips:
        try:
            variant = run(slip)
        except skip:
            continue
        if (differs is None or differs(variant)) and matches(variant):
            return explanation
    return None


def check_in_order(message: str, checklist: str) -> str:
    """``<message>. Check, in order: <checklist>``: the last resort of a diagnosis."""
    return f"{message}. Check, in order: {checklist}"


def opposite_sign(reason: str) -> Callable[[float], str | None]:
    """A ``scale_rule`` for ``diagnose_gradient``: ``it has the opposite sign (<reason>)``
    when the gradient is minus the reference's."""
    def rule(scale: float) -> str | None:
        if math.isclose(scale, -1.0, rel_tol=1e-2):
            return f"it has the opposite sign ({reason})"
        return None
    return rule


ACTOR_CRITIC_SIGN = opposite_sign("the loss is minus the objective for the policy and plus the "
                                  "squared error for the value")
"""The sign rule of an actor-critic loss's gradient (A2C's, A3C's)."""


def diagnose_gradient(where: str, have: list[float], want: list[float], checklist: str,
                      scale_rule: Callable[[float], str | None] | None = None,
                      previous: list[float] | None = None, accumulated: str | None = None,
                      slip: Callable[[], str | None] | None = None) -> str:
    """Why an optimiser step's gradient ``have`` is not the reference's ``want``, in order:

    1. ``scale_rule(c)`` when ``have`` is ``c * want`` (the sign, a wrong average);
    2. ``accumulated`` when ``have`` is ``want`` plus the student's ``previous`` gradient
       (``.grad`` not zeroed);
    3. ``slip()``, the explanation of a typical slip that reproduces the student's run;
    4. the first difference and the ``checklist``.

    Each explanation follows ``<where>: ``.
    """
    scale = scale_of(have, want)
    if scale is not None and scale_rule is not None:
        explanation = scale_rule(scale)
        if explanation is not None:
            return f"{where}: {explanation}"
    if previous is not None and accumulated is not None:
        if close(have, (np.asarray(want) + np.asarray(previous)).tolist()):
            return f"{where}: {accumulated}"
    if slip is not None:
        explanation = slip()
        if explanation is not None:
            return f"{where}: {explanation}"
    return check_in_order(f"{where} ({first_difference(have, want, 'grad')})", checklist)


def diagnose_rollout_update(
        case: Case, expected: dict, got: dict, index: int, where: str, checklist: str,
        slips: Iterable[tuple[Callable[..., Any], Callable[[Any], Any] | None, str]],
        call: Callable[[Callable[..., Any], dict, Callable[[Any], Any] | None], dict],
        accumulated: str | None = None) -> str:
    """``diagnose_gradient`` for update ``index`` of an actor-critic run (A2C's, A3C's) whose
    gradient (``"grad"``) differs: the sign (``ACTOR_CRITIC_SIGN``); ``accumulated`` when it is
    the reference's plus the student's previous one; then the first of ``slips`` (``(update,
    alter, explanation)``: the reference with one typical slip, and what changes each rollout
    for it) whose rerun of the case up to this update, ``call(update, inputs, alter)``, steps
    there with the student's gradient and not with the reference's.

    A slip reproduces the student's whole run (the rollouts follow the parameters), so the
    slip's gradient at this update is the student's exactly when it is the same slip."""
    want, have = expected["updates"][index], got["updates"][index]
    up_to_here = {**case.inputs, "updates": index + 1}

    def slip() -> str | None:
        return first_slip((((update, alter), explanation) for update, alter, explanation in slips),
                          lambda variant: call(variant[0], up_to_here, variant[1])
                          ["updates"][index]["grad"],
                          matches=lambda grad: close(have["grad"], grad),
                          differs=lambda grad: not close(grad, want["grad"]))

    return diagnose_gradient(where, have["grad"], want["grad"], checklist,
                             scale_rule=ACTOR_CRITIC_SIGN,
                             previous=got["updates"][index - 1]["grad"] if index > 0 else None,
                             accumulated=accumulated, slip=slip)
