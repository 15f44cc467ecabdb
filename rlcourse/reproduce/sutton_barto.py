"""Sutton & Barto (2018) Figures 13.1 and 13.2: REINFORCE on the short corridor.

The book's experiment: a linear softmax policy over the two actions (the corridor's cells
all look alike, so the policy is one preference per action), gamma = 1, plain stochastic
gradient steps, 1000 episodes, results averaged over 100 independent runs. The initial
preferences make ``p(right) = 0.05``, so the first episodes take about 82 steps.

All runs step in lockstep as arrays (one row per run); the dynamics, the returns and the loss
are the package's own (``corridor_next_state``, ``batched_discounted_returns``,
``reinforce_loss``), so these figures test the same code the lessons teach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rlcourse.algos.reinforce import LossFn, reinforce_loss
from rlcourse.envs.short_corridor import GOAL, P_STAR, RIGHT, V_STAR, corridor_next_state
from rlcourse.returns import batched_discounted_returns
from rlcourse.threads import torch_threads

INITIAL_P_RIGHT = 0.05


@dataclass
class CorridorCurves:
    """Total reward of every episode of every run, ``(runs, episodes)``, and final p(right)."""

    returns: np.ndarray
    final_p_right: np.ndarray

    def mean_curve(self) -> np.ndarray:
        """Average over runs: the curve the book plots, shape ``(episodes,)``."""
        return self.returns.mean(axis=0)

    def final_mean_return(self, last: int = 100) -> float:
        """Average total reward per episode over the last ``last`` episodes and all runs."""
        return float(self.returns[:, -last:].mean())


@torch_threads(1)  # (runs, 2) tensors: more threads only slow them down
def corridor_reinforce(runs: int, episodes: int, alpha: float, alpha_w: float | None = None,
                       seed: int = 0, max_steps: int = 1000,
                       loss_fn: LossFn = reinforce_loss) -> CorridorCurves:
    """REINFORCE (optionally with a learned constant baseline ``w``) for ``runs`` runs at once.

    After each episode, per run: ``theta <- theta + alpha * sum_t (G_t - b_t) grad log pi(A_t)``
    where ``b_t = 0`` without a baseline, and with one ``b_t = w`` and
    ``w <- w + alpha_w (G_t - w)`` step by step (Sutton & Barto's REINFORCE with baseline,
    gamma = 1). Episodes longer than ``max_steps`` are cut off there.
    """
    if runs < 1 or episodes < 1:
        raise ValueError(f"runs and episodes must be positive, got {runs} and {episodes}")
    if alpha <= 0 or (alpha_w is not None and alpha_w <= 0):
        raise ValueError(f"step sizes must be positive, got alpha={alpha}, alpha_w={alpha_w}")
    rng = np.random.default_rng(seed)
    half_gap = 0.5 * math.log(INITIAL_P_RIGHT / (1 - INITIAL_P_RIGHT))
    theta = torch.tensor([-half_gap, half_gap], dtype=torch.float64).repeat(runs, 1)
    w = np.zeros(runs)
    totals = np.zeros((runs, episodes))
    run_index = np.arange(runs)
    for episode in range(episodes):
        p_right = torch.softmax(theta, dim=1)[:, RIGHT].numpy()
        state = np.zeros(runs, dtype=np.int64)
        alive = np.ones(runs, dtype=bool)
        action_steps, alive_steps = [], []
        for _ in range(max_steps):
            action = (rng.random(runs) < p_right).astype(np.int64)
            action_steps.append(action)
            alive_steps.append(alive.copy())
            state = np.where(alive, corridor_next_state(state, action), state)
            alive &= state != GOAL
            if not alive.any():
                break
        mask = torch.as_tensor(np.stack(alive_steps))  # (T, runs)
        actions = torch.as_tensor(np.stack(action_steps))  # (T, runs)
        rewards = -mask.to(torch.float64)  # -1 on every step, the step into the goal included
        returns = batched_discounted_returns(rewards, 1.0)
        totals[:, episode] = rewards.sum(0).numpy()

        advantages = returns.clone()
        if alpha_w is not None:
            for t in range(len(returns)):  # the book's step-by-step update of w
                delta = returns[t].numpy() - w
                advantages[t] = torch.as_tensor(delta)
                w = w + alpha_w * delta * mask[t].numpy()
        theta.requires_grad_(True)
        log_probs = torch.log_softmax(theta, dim=1)[run_index[None, :].repeat(len(mask), 0),
                                                    actions]
        # Runs are independent: the sum over runs of their losses gives each run its own gradient.
        loss = loss_fn(log_probs[mask], advantages[mask], 1)
        (gradient,) = torch.autograd.grad(loss, theta)
        theta = (theta - alpha * gradient).detach()
    return CorridorCurves(totals, torch.softmax(theta, dim=1)[:, RIGHT].numpy())


def _plot(curves: dict[str, np.ndarray], title: str, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for label, curve in curves.items():
        ax.plot(np.arange(1, len(curve) + 1), curve, label=label)
    ax.axhline(V_STAR, color="k", linestyle="--", linewidth=1, label=f"v* = {V_STAR:.2f}")
    ax.set_ylim(-90, -10)
    ax.set_xlabel("episode")
    ax.set_ylabel("total reward on episode (mean over runs)")
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


FIGURE_13_1_ALPHAS = {"2^-12": 2.0**-12, "2^-13": 2.0**-13, "2^-14": 2.0**-14}


def figure_13_1(quick: bool = False, out_dir: Path | None = None, seed: int = 0) -> dict[str, Any]:
    """REINFORCE at the book's three step sizes; ``final_mean_return`` is the best one's."""
    runs = 10 if quick else 100
    episodes = 200 if quick else 1000
    results, curves = {}, {}
    for name, alpha in FIGURE_13_1_ALPHAS.items():
        result = corridor_reinforce(runs, episodes, alpha, seed=seed)
        curves[f"alpha = {name}"] = result.mean_curve()
        results[name] = {"final_mean_return": result.final_mean_return(),
                         "final_p_right": float(result.final_p_right.mean())}
    if out_dir is not None:
        _plot(curves, "Figure 13.1: REINFORCE on the short corridor", out_dir / "figure_13_1.png")
    best = max(results, key=lambda name: results[name]["final_mean_return"])
    return {"id": "sutton-barto-13.1", "runs": runs, "episodes": episodes,
            "final_mean_return": results[best]["final_mean_return"], "best_alpha": best,
            "v_star": V_STAR,
            "p_star": P_STAR, "by_alpha": results,
            "published": "with a good step size the curve approaches v* = -11.6 in 1000 episodes"}


def figure_13_2(quick: bool = False, out_dir: Path | None = None, seed: int = 0) -> dict[str, Any]:
    """REINFORCE (alpha = 2^-13) against REINFORCE with baseline (2^-9, alpha_w = 2^-6)."""
    runs = 10 if quick else 100
    episodes = 200 if quick else 1000
    plain = corridor_reinforce(runs, episodes, 2.0**-13, seed=seed)
    with_baseline = corridor_reinforce(runs, episodes, 2.0**-9, alpha_w=2.0**-6, seed=seed)
    if out_dir is not None:
        _plot({"REINFORCE, alpha = 2^-13": plain.mean_curve(),
               "with baseline, alpha = 2^-9, alpha_w = 2^-6": with_baseline.mean_curve()},
              "Figure 13.2: REINFORCE with and without baseline", out_dir / "figure_13_2.png")

    def first_episode_within(curves: CorridorCurves, margin: float) -> int | None:
        smooth = np.convolve(curves.mean_curve(), np.ones(20) / 20, mode="valid")
        hits = np.nonzero(smooth >= V_STAR - margin)[0]
        return int(hits[0]) + 20 if len(hits) else None

    return {"id": "sutton-barto-13.2", "runs": runs, "episodes": episodes, "v_star": V_STAR,
            "without_baseline": {"final_mean_return": plain.final_mean_return(),
                                 "first_episode_within_2": first_episode_within(plain, 2.0)},
            "with_baseline": {"final_mean_return": with_baseline.final_mean_return(),
                              "first_episode_within_2": first_episode_within(with_baseline, 2.0)},
            "published": "with a baseline, learning is much faster at the same final value"}

