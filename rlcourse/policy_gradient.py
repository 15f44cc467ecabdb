"""The policy-gradient theorem on a small MDP, exactly and by Monte Carlo (lesson 05).

A finite MDP with states ``0..S-1``, actions ``0..A-1`` and an absorbing terminal state: from
``(s, a)`` the next state is ``s'`` with probability ``P[s, a, s']`` and the episode terminates
with probability ``1 - sum_s' P[s, a, s']``; the reward is ``R[s, a]``. A tabular softmax
policy ``pi_theta(a|s) = exp(theta[s, a]) / sum_b exp(theta[s, b])``.

Exact quantities by linear algebra, with ``P_pi[s, s'] = sum_a pi(a|s) P[s, a, s']`` and
``r_pi[s] = sum_a pi(a|s) R[s, a]``:

    v_pi = (I - gamma P_pi)^{-1} r_pi                         (Bellman equation, solved)
    q_pi[s, a] = R[s, a] + gamma sum_s' P[s, a, s'] v_pi[s']
    J(theta) = sum_s rho_0(s) v_pi(s)
    d_pi = rho_0^T (I - gamma P_pi)^{-1}       d(s) = sum_t gamma^t Pr(s_t = s)  (not normalised)

The policy-gradient theorem (Sutton & Barto, section 13.2, here with the discounted weighting
of the start-state objective) says

    grad J(theta) = sum_s d_pi(s) sum_a q_pi(s, a) grad pi_theta(a|s),

which for the softmax is ``dJ/dtheta[s, b] = d(s) pi(b|s) (q(s, b) - v(s))``. This module
computes it three ways (the theorem, automatic differentiation of the linear solve, central
finite differences) and estimates it from sampled episodes with each score ``Psi_t`` of the
actor-critic table:

    g = sum_t gamma^t Psi_t grad log pi(a_t|s_t),   grad_theta[s] log pi(a|s) = onehot(a) - pi(.|s).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import overload

import numpy as np
import torch

ESTIMATORS = ("return", "q", "advantage", "td", "return, no gamma^t")


@dataclass(frozen=True)
class FiniteMDP:
    """``P`` ``(S, A, S)`` (rows sum to at most 1: the rest is termination), ``R`` ``(S, A)``,
    ``rho0`` ``(S,)`` the start distribution rho_0, ``gamma`` in ``[0, 1]``."""

    P: np.ndarray
    R: np.ndarray
    rho0: np.ndarray
    gamma: float

    def __post_init__(self) -> None:
        S, A = self.R.shape
        if self.P.shape != (S, A, S):
            raise ValueError(f"P must have shape (S, A, S) = {(S, A, S)}, got {self.P.shape}")
        if (self.P < 0).any() or (self.P.sum(-1) > 1 + 1e-12).any():
            raise ValueError("P must be non-negative with rows summing to at most 1")
        if self.rho0.shape != (S,) or abs(self.rho0.sum() - 1) > 1e-9 or (self.rho0 < 0).any():
            raise ValueError(f"rho0 must be a distribution over the {S} states")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {self.gamma}")

    @property
    def num_states(self) -> int:
        return self.R.shape[0]

    @property
    def num_actions(self) -> int:
        return self.R.shape[1]


def small_mdp(num_states: int = 3, num_actions: int = 2, gamma: float = 0.9,
              terminate: float = 0.2, seed: int = 0) -> FiniteMDP:
    """A random MDP drawn once from ``seed``: Dirichlet transitions, each pair terminating with
    probability ``terminate``, rewards ``N(0, 1)`` rounded to 0.1, starts uniform."""
    if not 0.0 < terminate <= 1.0:
        raise ValueError(f"terminate must lie in (0, 1], got {terminate}")
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(num_states), size=(num_states, num_actions)) * (1 - terminate)
    R = np.round(rng.normal(size=(num_states, num_actions)), 1)
    return FiniteMDP(P, R, np.full(num_states, 1.0 / num_states), gamma)


@overload
def softmax_policy(theta: torch.Tensor) -> torch.Tensor: ...


@overload
def softmax_policy(theta: np.ndarray) -> np.ndarray: ...


def softmax_policy(theta: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """``pi[s, a] = softmax(theta[s])[a]``, shape ``(S, A)`` (NumPy in, NumPy out)."""
    if isinstance(theta, torch.Tensor):
        return torch.softmax(theta, dim=-1)
    z = np.exp(theta - theta.max(-1, keepdims=True))
    return z / z.sum(-1, keepdims=True)


@dataclass(frozen=True)
class Exact:
    """The exact values of a policy: ``v`` ``(S,)``, ``q`` ``(S, A)``, ``d`` ``(S,)``, ``J``."""

    pi: np.ndarray
    v: np.ndarray
    q: np.ndarray
    d: np.ndarray
    J: float


def _objective(mdp: FiniteMDP, theta: torch.Tensor) -> tuple[torch.Tensor, ...]:
    P, R = torch.as_tensor(mdp.P), torch.as_tensor(mdp.R)
    rho0 = torch.as_tensor(mdp.rho0)
    pi = softmax_policy(theta)
    P_pi = torch.einsum("sa,sat->st", pi, P)
    r_pi = (pi * R).sum(-1)
    system = torch.eye(mdp.num_states, dtype=theta.dtype) - mdp.gamma * P_pi
    v = torch.linalg.solve(system, r_pi)
    q = R + mdp.gamma * P @ v
    d = torch.linalg.solve(system.T, rho0)  # d^T = rho_0^T (I - gamma P_pi)^{-1}
    return pi, v, q, d, rho0 @ v


def exact(mdp: FiniteMDP, theta: np.ndarray) -> Exact:
    """``v_pi``, ``q_pi``, ``d_pi`` and ``J`` of ``pi_theta`` by solving the linear systems."""
    _check_theta(mdp, theta)
    with torch.no_grad():
        pi, v, q, d, J = _objective(mdp, torch.as_tensor(theta, dtype=torch.float64))
    return Exact(pi.numpy(), v.numpy(), q.numpy(), d.numpy(), float(J))


def objective(mdp: FiniteMDP, theta: np.ndarray) -> float:
    """``J(theta) = rho_0^T (I - gamma P_pi)^{-1} r_pi``."""
    return exact(mdp, theta).J


def theorem_gradient(mdp: FiniteMDP, theta: np.ndarray) -> np.ndarray:
    """``sum_s d(s) sum_a q(s, a) grad pi(a|s)``: for the softmax, ``d(s) pi(b|s) (q(s,b) -
    v(s))`` at ``[s, b]``; shape ``(S, A)``."""
    values = exact(mdp, theta)
    return values.d[:, None] * values.pi * (values.q - values.v[:, None])


def autograd_gradient(mdp: FiniteMDP, theta: np.ndarray) -> np.ndarray:
    """``grad J`` by differentiating the linear solve (float64 autograd); shape ``(S, A)``."""
    _check_theta(mdp, theta)
    t = torch.tensor(theta, dtype=torch.float64, requires_grad=True)
    J = _objective(mdp, t)[-1]
    (grad,) = torch.autograd.grad(J, t)
    return grad.numpy()


def finite_difference_gradient(mdp: FiniteMDP, theta: np.ndarray,
                               eps: float = 1e-5) -> np.ndarray:
    """Central differences ``(J(theta + eps e_i) - J(theta - eps e_i)) / (2 eps)``."""
    _check_theta(mdp, theta)
    grad = np.zeros_like(theta, dtype=float)
    for index in np.ndindex(theta.shape):
        step = np.zeros_like(theta, dtype=float)
        step[index] = eps
        grad[index] = (objective(mdp, theta + step) - objective(mdp, theta - step)) / (2 * eps)
    return grad


def _check_theta(mdp: FiniteMDP, theta: np.ndarray) -> None:
    if np.shape(theta) != (mdp.num_states, mdp.num_actions):
        raise ValueError(f"theta must have shape (S, A) = {(mdp.num_states, mdp.num_actions)}, "
                         f"got {np.shape(theta)}")


# --- Monte-Carlo estimators ------------------------------------------------------------------


def gradient_samples(mdp: FiniteMDP, theta: np.ndarray, estimator: str, episodes: int,
                     rng: np.random.Generator, q_hat: np.ndarray | None = None,
                     v_hat: np.ndarray | None = None, max_steps: int = 400) -> np.ndarray:
    """One gradient estimate per sampled episode, shape ``(episodes, S, A)``.

    ``g = sum_t gamma^t Psi_t (onehot(a_t) - pi(.|s_t))`` placed in row ``s_t``, with ``Psi_t``
    one of ``ESTIMATORS``: ``G_t``; ``q_hat[s_t, a_t]``; ``q_hat[s_t, a_t] - v_hat[s_t]``;
    ``r_t + gamma (1 - terminated_t) v_hat[s_{t+1}] - v_hat[s_t]``; or ``G_t`` without the
    ``gamma^t``. The critics default to the exact ``q_pi`` and ``v_pi``. Episodes are cut at
    ``max_steps`` (choose it so that ``gamma^max_steps`` and the chance of reaching it are
    negligible).
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    _check_theta(mdp, theta)
    values = exact(mdp, theta)
    q_hat = values.q if q_hat is None else np.asarray(q_hat, dtype=float)
    v_hat = values.v if v_hat is None else np.asarray(v_hat, dtype=float)
    S, A, gamma = mdp.num_states, mdp.num_actions, mdp.gamma
    pi = values.pi
    # Next-state distribution with the terminal state as index S.
    next_probs = np.concatenate([mdp.P, 1.0 - mdp.P.sum(-1, keepdims=True)], axis=-1)
    next_cdf = np.cumsum(next_probs, axis=-1)
    action_cdf = np.cumsum(pi, axis=-1)

    state = rng.choice(S, size=episodes, p=mdp.rho0)
    alive = np.ones(episodes, dtype=bool)
    steps = []  # per step: (state, action, reward, next_state, alive) arrays of length n
    for _ in range(max_steps):
        if not alive.any():
            break
        s = np.where(alive, state, 0)
        a = np.minimum((rng.random(episodes)[:, None] > action_cdf[s]).sum(-1), A - 1)
        s_next = (rng.random(episodes)[:, None] > next_cdf[s, a]).sum(-1)
        s_next = np.minimum(s_next, S)  # guard against rounding at the top of the cdf
        steps.append((s, a, mdp.R[s, a], s_next, alive.copy()))
        alive = alive & (s_next < S)
        state = np.where(alive, s_next, 0)

    T = len(steps)
    rewards = np.stack([r * m for (_, _, r, _, m) in steps]) if T else np.zeros((0, episodes))
    returns = np.zeros_like(rewards)
    running = np.zeros(episodes)
    for t in range(T - 1, -1, -1):
        running = rewards[t] + gamma * running
        returns[t] = running
    grads = np.zeros((episodes, S, A))
    rows = np.arange(episodes)
    v_ext = np.append(v_hat, 0.0)  # the terminal state has value 0
    for t, (s, a, r, s_next, m) in enumerate(steps):
        if estimator.startswith("return"):
            psi = returns[t]
        elif estimator == "q":
            psi = q_hat[s, a]
        elif estimator == "advantage":
            psi = q_hat[s, a] - v_hat[s]
        else:
            psi = r + gamma * v_ext[s_next] - v_hat[s]
        weight = psi * m * (1.0 if estimator == "return, no gamma^t" else gamma**t)
        score = -pi[s]  # (n, A): grad log pi = onehot(a) - pi(.|s)
        score[rows, a] += 1.0
        grads[rows, s] += weight[:, None] * score
    return grads


@dataclass(frozen=True)
class EstimatorStats:
    """Bias and variance of an estimator against the exact gradient.

    ``bias`` ``(S, A)`` is the sample mean minus the exact gradient and ``bias_se`` its standard
    error; ``bias_norm`` is ``||bias||``; ``z_max`` the largest ``|bias| / se`` over the
    entries (about 3 or less for an unbiased estimator); ``variance`` the total variance
    ``E||g - E g||^2`` of one episode's estimate, with its standard error.
    """

    estimator: str
    episodes: int
    bias: np.ndarray
    bias_se: np.ndarray
    bias_norm: float
    z_max: float
    variance: float
    variance_se: float


def estimator_stats(samples: np.ndarray, exact_gradient: np.ndarray,
                    estimator: str = "") -> EstimatorStats:
    """Summarise ``gradient_samples`` output ``(n, S, A)`` against ``exact_gradient``."""
    n = len(samples)
    if n < 2:
        raise ValueError("estimator_stats needs at least 2 samples")
    mean = samples.mean(0)
    se = samples.std(0, ddof=1) / np.sqrt(n)
    bias = mean - exact_gradient
    squared = ((samples - mean) ** 2).reshape(n, -1).sum(-1)  # ||g_i - mean||^2
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(se > 0, np.abs(bias) / se, 0.0)
    return EstimatorStats(estimator, n, bias, se, float(np.linalg.norm(bias)), float(z.max()),
                          float(squared.mean() * n / (n - 1)),
                          float(squared.std(ddof=1) / np.sqrt(n)))
