"""n-step temporal-difference prediction (Sutton & Barto, section 7.1).

The n-step return from time ``t`` adds ``n`` rewards and then trusts the current estimate:

    G_{t:t+n} = R_{t+1} + gamma R_{t+2} + ... + gamma^(n-1) R_{t+n} + gamma^n V(S_{t+n}),

where the sum stops at the episode's end ``T`` and the bootstrap term is dropped when the
episode terminated within the ``n`` steps (``t + n >= T``): a terminal state is worth 0.
``n = 1`` is the TD(0) target, ``n >= T`` the Monte-Carlo return. The tabular update is

    V(S_tau) <- V(S_tau) + alpha [G_{tau:tau+n} - V(S_tau)],

made for ``tau = t - n + 1`` once ``R_{t+1}`` has been seen, i.e. for every visited state in
order of time. A truncated episode (a time limit, not a terminal state) still bootstraps: the
state it stopped in has a value like any other.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

ReturnFn = Callable[[torch.Tensor, torch.Tensor, float, torch.Tensor], torch.Tensor]


def _check_gamma(gamma: float) -> None:
    if not 0.0 <= float(gamma) <= 1.0:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}")


def n_step_return(rewards: torch.Tensor, next_value: torch.Tensor, gamma: float,
                  terminated: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
    """The n-step return of one window of rewards, or of a batch of windows.

        G = sum_{k=0}^{h-1} gamma^k rewards[..., k] + gamma^h * (1 - terminated) * next_value

    with ``h`` the number of rewards in the window (``rewards.shape[-1]``, or ``lengths``).

    Args:
        rewards: shape ``(..., n)``, float: ``R_{t+1} .. R_{t+n}`` along the last axis.
        next_value: shape ``(...)``: the estimate ``V(S_{t+h})`` (or a Q-target for DQN) of the
            state the window ends in. Ignored where ``terminated``.
        gamma: discount factor in ``[0, 1]``.
        terminated: bool, shape ``(...)``: True where the episode reached a terminal state
            within the window, so nothing is bootstrapped. A window cut short by truncation
            (a time limit) is *not* terminated and bootstraps from the state it stopped in.
        lengths: optional int, shape ``(...)``, each in ``0 .. n``: how many of the ``n``
            rewards belong to the window (the rest are ignored) and so the power ``h`` of the
            bootstrap discount. Needed for fixed-size batches whose windows were cut short,
            e.g. n-step DQN transitions that end in a truncation. Default: all ``n``.

    Returns:
        shape ``(...)`` (the broadcast of ``rewards.shape[:-1]``, ``next_value.shape`` and
        ``terminated.shape``), dtype of ``rewards``.
    """
    _check_gamma(gamma)
    rewards = torch.as_tensor(rewards)
    if rewards.dim() < 1 or not rewards.is_floating_point():
        raise ValueError("rewards must be a floating-point tensor of shape (..., n), rewards "
                         f"along the last axis; got dtype {rewards.dtype} and shape "
                         f"{tuple(rewards.shape)}")
    next_value = torch.as_tensor(next_value, dtype=rewards.dtype)
    terminated = torch.as_tensor(terminated)
    if terminated.dtype != torch.bool:
        raise ValueError(f"terminated must be a bool tensor, got dtype {terminated.dtype}")
    try:  # numpy's check: torch.broadcast_shapes costs more than the arithmetic here
        np.broadcast_shapes(tuple(rewards.shape[:-1]), tuple(next_value.shape),
                            tuple(terminated.shape))
    except ValueError:
        raise ValueError(
            f"rewards.shape[:-1] {tuple(rewards.shape[:-1])}, next_value.shape "
            f"{tuple(next_value.shape)} and terminated.shape {tuple(terminated.shape)} must "
            "broadcast together (one window per entry)") from None
    window = rewards.shape[-1]
    steps = torch.arange(window, device=rewards.device)
    discounts = torch.pow(torch.as_tensor(gamma, dtype=rewards.dtype), steps.to(rewards.dtype))
    if lengths is None:
        discounted_rewards = (rewards * discounts).sum(-1)
        horizon = torch.as_tensor(float(window), dtype=rewards.dtype)
    else:
        lengths = torch.as_tensor(lengths)
        if lengths.dtype.is_floating_point or lengths.dtype == torch.bool:
            raise ValueError(f"lengths must be an integer tensor, got dtype {lengths.dtype}")
        if lengths.numel() and (lengths.min() < 0 or lengths.max() > window):
            raise ValueError(f"lengths must lie in 0 .. {window} (the window size), got values "
                             f"from {int(lengths.min())} to {int(lengths.max())}")
        inside = steps < lengths.unsqueeze(-1)
        discounted_rewards = torch.where(inside, rewards * discounts, 0.0).sum(-1)
        horizon = lengths.to(rewards.dtype)
    bootstrap = torch.pow(torch.as_tensor(gamma, dtype=rewards.dtype), horizon) * next_value
    # where(), not a multiplication by (1 - terminated): a terminal next_value may be inf or nan.
    return discounted_rewards + torch.where(terminated, torch.zeros_like(bootstrap), bootstrap)


def n_step_td_episode(values: torch.Tensor, states: torch.Tensor, rewards: torch.Tensor,
                      lengths: torch.Tensor, n: int, alpha: float | torch.Tensor,
                      gamma: float = 1.0, return_fn: ReturnFn = n_step_return) -> torch.Tensor:
    """Tabular n-step TD prediction over one episode of each of ``R`` runs, all at once.

    For ``tau = 0, 1, .., T_r - 1`` in order, every run ``r`` makes the book's update

        V(S_tau) <- V(S_tau) + alpha [G_{tau:tau+n} - V(S_tau)],

    with ``G_{tau:tau+n} = return_fn(R_{tau+1..min(tau+n, T_r)}, V(S_{tau+n}), gamma,
    terminated = tau + n >= T_r)``. Updating after the episode in order of ``tau`` gives the same
    values as the online algorithm, since the behaviour does not depend on ``V``.

    Args:
        values: shape ``(..., R, S)``, float: one value table per run (and per leading index,
            e.g. one per step size). Updated in place and returned.
        states: shape ``(T + 1, R)``, int: ``S_0 .. S_T`` of each run, padded after its end
            with its terminal state.
        rewards: shape ``(T, R)``, float: ``R_1 .. R_T``, 0 after each run's end.
        lengths: shape ``(R,)``, int in ``1 .. T``: the length ``T_r`` of each run's episode.
            Every episode must have ended in a terminal state (as in the book).
        n: the number of steps, ``n >= 1``.
        alpha: step size in ``[0, 1]``; a float, or a tensor of shape ``values.shape[:-2]``
            giving each leading index its own step size.
        gamma: discount factor in ``[0, 1]``.
        return_fn: the n-step return, ``n_step_return`` by default. Any other function gets
            the window as ``(..., R, h)`` and ``next_value`` and ``terminated`` as ``(..., R)``
            (``n_step_return`` itself gets the window ``(R, h)`` and broadcasts, which saves
            copying it for every leading index).

    Returns:
        ``values``, updated.
    """
    _check_gamma(gamma)
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    values, states, rewards, lengths = (torch.as_tensor(x) for x in
                                        (values, states, rewards, lengths))
    if values.dim() < 2 or not values.is_floating_point():
        raise ValueError(f"values must be a float tensor of shape (..., R, S), got dtype "
                         f"{values.dtype} and shape {tuple(values.shape)}")
    runs, num_states = values.shape[-2:]
    if rewards.dim() != 2 or rewards.shape[1] != runs:
        raise ValueError(f"rewards must have shape (T, R) with R = {runs} runs, got "
                         f"{tuple(rewards.shape)}")
    horizon = rewards.shape[0]
    if states.shape != (horizon + 1, runs) or states.is_floating_point():
        raise ValueError(f"states must be integer with shape (T + 1, R) = {(horizon + 1, runs)}, "
                         f"got dtype {states.dtype} and shape {tuple(states.shape)}")
    if states.numel() and (states.min() < 0 or states.max() >= num_states):
        raise ValueError(f"states must index the {num_states} entries of a value table, got "
                         f"values from {int(states.min())} to {int(states.max())}")
    if lengths.shape != (runs,) or lengths.is_floating_point():
        raise ValueError(f"lengths must be integer with shape (R,) = ({runs},), got dtype "
                         f"{lengths.dtype} and shape {tuple(lengths.shape)}")
    if runs and (lengths.min() < 1 or lengths.max() > horizon):
        raise ValueError(f"lengths must lie in 1 .. T = {horizon}, got values from "
                         f"{int(lengths.min())} to {int(lengths.max())}")
    alpha = torch.as_tensor(alpha, dtype=values.dtype)
    if alpha.shape not in ((), values.shape[:-2]):
        raise ValueError(f"alpha must be a number or a tensor of shape values.shape[:-2] = "
                         f"{tuple(values.shape[:-2])}, got shape {tuple(alpha.shape)}")
    if alpha.numel() and (alpha.min() < 0 or alpha.max() > 1):
        raise ValueError(f"step sizes must lie in [0, 1], got {alpha.tolist()}")
    alpha = alpha.unsqueeze(-1) if alpha.dim() else alpha  # broadcast over the runs
    rewards = rewards.to(values.dtype)
    run_index = torch.arange(runs)
    times = torch.arange(horizon).unsqueeze(1)
    # Termination (not a time limit) ends every episode, so no window reaching past the end
    # bootstraps; the zero padding after the end adds nothing to the sum.
    terminated = lengths <= times + n  # (T, R)
    active = (times < lengths).to(values.dtype)  # (T, R): runs still going at time tau
    for tau in range(int(lengths.max())):
        end = min(tau + n, horizon)
        window = rewards[tau:end].T  # (R, h): R_{tau+1} .. R_{tau+h}, zeros after the end
        next_value = values[..., run_index, states[end]]  # (..., R): V(S_{tau+n})
        if return_fn is n_step_return:  # broadcasts: no (..., R, h) copy of the window
            target = n_step_return(window, next_value, gamma, terminated[tau])
        else:  # any other function (a student's) gets every argument in the same shape
            target = return_fn(window.expand(*next_value.shape, window.shape[-1]), next_value,
                               gamma, terminated[tau].expand(next_value.shape))
        current = values[..., run_index, states[tau]]
        values[..., run_index, states[tau]] = current + alpha * (target - current) * active[tau]
    return values
