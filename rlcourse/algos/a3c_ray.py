"""A3C on a Ray cluster: the workers are Ray actors on any nodes, the parameters live in a
parameter-server actor.

The algorithm is ``rlcourse.algos.a3c``'s, unchanged: each worker pulls the parameters, rolls
out ``t_max`` steps, runs the same ``update_fn(local_model, global_model, optimizer, rollout,
config)`` and so pushes its gradients. Here ``global_model`` is the worker's mirror of the
server's parameters and ``optimizer`` a stand-in whose ``step()`` sends the mirror's gradients
to the server; the server applies them with the real optimiser, one push at a time, and answers
with the new parameters. The pushes of different workers interleave freely: updates are
asynchronous, as with processes, but each is applied whole (a parameter server instead of
Hogwild's lock-free writes). Ray does the scheduling, the transport and the fault reports;
this module only says what runs where.

    rlcourse train a3c --env CartPole-v1 --backend ray --workers 8              # local Ray
    rlcourse train a3c --env CartPole-v1 --backend ray --address HOST:6379      # a cluster

Install with ``pip install -e ".[distributed]"``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, cast

import numpy as np
import torch

from rlcourse.algos.a3c import (
    A3CConfig,
    OptimizerFn,
    UpdateFn,
    WorkerError,
    a3c_update,
    collect_worker_rollout,
    make_shared_optimizer,
)
from rlcourse.networks import ActorCritic, ActorCriticSpec
from rlcourse.runs import EpisodeLog
from rlcourse.training import TrainingSession, UpdateLog, annealed, set_learning_rate


def _require_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ImportError("--backend ray needs Ray: pip install -e \".[distributed]\" (or pip "
                          "install ray)") from None
    return ray


def init_ray(address: str | None = None, num_cpus: int | None = None) -> None:
    """``ray.init``: join the cluster at ``address``, or start a local instance.

    A local instance runs its workers at the priority of the process that started it: Ray
    nices them by 15, which on a busy laptop starves them (importing torch in a worker took
    143 s instead of 8 s on this course's 2-core machine while two trainings ran). On a
    cluster, the cluster's own setting stands.
    """
    ray = _require_ray()
    if not address:
        os.environ.setdefault("RAY_worker_niceness", "0")
    ray.init(address=address or None, num_cpus=None if address else num_cpus,
             include_dashboard=False, log_to_driver=False)


class ParameterServer:
    """Holds the global actor-critic and its optimiser; applies pushed gradients in turn."""

    def __init__(self, spec: dict, config: A3CConfig,
                 optimizer_fn: OptimizerFn | None = None,
                 initial_state: dict | None = None) -> None:
        torch.set_num_threads(1)
        torch.manual_seed(config.seed)
        self.config = config
        self.model = ActorCritic(spec)
        if initial_state is not None:  # config.init_from's weights, read by the driver
            self.model.load_state_dict(initial_state)
        # The same optimiser as with processes (its statistics are shared with no one here).
        self.optimizer = (optimizer_fn or make_shared_optimizer)(self.model, config)
        self.steps = 0
        self.stopped = False
        self.episodes: list[tuple[int, int, float, int]] = []
        self.updates: list[tuple[int, dict[str, float]]] = []

    def parameters(self) -> list[np.ndarray]:
        """The current parameters, in ``model.parameters()`` order."""
        return [p.detach().numpy().copy() for p in self.model.parameters()]

    def push(self, rank: int, gradients: list[np.ndarray | None], steps: int,
             episodes: list[tuple[float, int]], metrics: dict[str, float]
             ) -> tuple[list[np.ndarray], bool]:
        """Apply one worker's gradients; return the new parameters and whether to stop."""
        for parameter, gradient in zip(self.model.parameters(), gradients, strict=True):
            parameter.grad = None if gradient is None else torch.from_numpy(gradient)
        if self.config.anneal_lr:
            set_learning_rate(self.optimizer, annealed(self.config.learning_rate, self.steps,
                                                       self.config.total_steps))
        self.optimizer.step()
        self.steps += steps
        self.episodes.extend((rank, self.steps, ret, length) for ret, length in episodes)
        self.updates.append((self.steps, {**metrics}))
        done = self.stopped or self.steps >= self.config.total_steps
        return self.parameters(), done

    def stop(self) -> None:
        """Tell every worker to stop at its next push."""
        self.stopped = True

    def drain(self) -> tuple[int, list, list, list[np.ndarray]]:
        """Steps so far, the episodes and updates since the last call, and the parameters."""
        episodes, updates = self.episodes, self.updates
        self.episodes, self.updates = [], []
        return self.steps, episodes, updates, self.parameters()


class _GradientPush:
    """The optimiser a worker's ``update_fn`` sees: ``step()`` sends the mirror's gradients."""

    def __init__(self, mirror: ActorCritic, send: Callable[[list[np.ndarray | None]], None]
                 ) -> None:
        self.mirror, self.send = mirror, send

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Nothing to clear: each push takes the gradients handed over for it."""

    def step(self) -> None:
        """Send the gradients the update handed to the mirror's parameters."""
        self.send([None if p.grad is None else p.grad.detach().numpy().copy()
                   for p in self.mirror.parameters()])


class RayWorker:
    """One actor-learner on whichever node Ray placed it."""

    def __init__(self, rank: int, spec: dict, config: A3CConfig,
                 update_fn: UpdateFn | None) -> None:
        import numpy as np

        from rlcourse.envs.vector import make_vector_env
        from rlcourse.seeding import seed_everything
        from rlcourse.training import VectorStepper

        torch.set_num_threads(1)
        seed_everything(config.seed + rank)
        self.rank, self.config = rank, config
        self.update = update_fn or a3c_update
        self.envs = make_vector_env(config.env_id, 1)
        self.stepper = VectorStepper(self.envs, config.seed + rank, obs_dtype=np.float32)
        self.local_model, self.mirror = ActorCritic(spec), ActorCritic(spec)

    def run(self, server: Any, initial: list[np.ndarray]) -> int:
        """Pull, roll out, update, push, until the server says stop; returns steps taken."""
        import ray

        parameters, done, reported = initial, False, 0
        pushed: list[Any] = []
        while not done:
            _load(self.mirror, parameters)
            self.local_model.load_state_dict(self.mirror.state_dict())
            before = self.stepper.steps
            rollout = collect_worker_rollout(self.stepper, self.local_model, self.config.t_max,
                                             self.envs.single_action_space)
            pushed.clear()
            # Duck-typed: an update_fn calls only the optimiser's zero_grad and step.
            push = cast(torch.optim.Optimizer, _GradientPush(self.mirror, pushed.append))
            metrics = self.update(self.local_model, self.mirror, push, rollout, self.config)
            log = self.stepper.log
            episodes = list(zip(log.returns[reported:], log.lengths[reported:], strict=True))
            reported = len(log)
            gradients = pushed[0] if pushed else [None] * len(parameters)
            parameters, done = ray.get(server.push.remote(
                self.rank, gradients, self.stepper.steps - before, episodes, metrics))
        self.stepper.close()
        return self.stepper.steps


def _load(model: ActorCritic, parameters: list[np.ndarray]) -> None:
    with torch.no_grad():
        for parameter, value in zip(model.parameters(), parameters, strict=True):
            parameter.copy_(torch.tensor(value))  # Ray hands over read-only arrays


def run_on_ray(session: TrainingSession, global_model: ActorCritic, spec: ActorCriticSpec,
               log: EpisodeLog, updates: UpdateLog, update_fn: UpdateFn | None,
               optimizer_fn: OptimizerFn | None) -> int:
    """``rlcourse.algos.a3c.run_worker_processes`` with Ray actors (see the module docstring):
    the server's network starts from ``global_model``'s weights where ``config.init_from``
    named them, and ``global_model`` follows the server's parameters; returns the steps
    taken."""
    ray = _require_ray()
    config = cast(A3CConfig, session.config)  # the session run_a3c opened
    started_here = not ray.is_initialized()
    if started_here:
        init_ray(config.address, config.worker_count)
    server_class = ray.remote(num_cpus=0)(ParameterServer)
    worker_class = ray.remote(num_cpus=1)(RayWorker)
    initial_state = global_model.state_dict() if config.init_from else None
    server = server_class.remote(spec.to_dict(), config, optimizer_fn, initial_state)
    workers = [worker_class.remote(rank, spec.to_dict(), config, update_fn)
               for rank in range(config.worker_count)]
    initial = ray.get(server.parameters.remote())
    _load(global_model, initial)
    runs = [worker.run.remote(server, initial) for worker in workers]
    steps = 0
    try:
        pending = list(runs)
        while pending:
            finished, pending = ray.wait(pending, timeout=0.2)
            for future in finished:
                try:
                    ray.get(future)
                except Exception as error:  # noqa: BLE001  (Ray wraps the worker's error)
                    raise WorkerError(f"A3C stopped: a Ray worker failed: {error}") from None
            steps, episodes, new_updates, parameters = ray.get(server.drain.remote())
            _load(global_model, parameters)
            for rank, step, episode_return, length in episodes:
                log.add(step, episode_return, length, session.wall_s, rank)
            for step, metrics in new_updates:
                updates.add(step, metrics)
            if session.report(min(steps, config.total_steps), log):
                ray.get(server.stop.remote())
    except KeyboardInterrupt:
        session.stopped_early_at_step = min(steps, config.total_steps)
    finally:
        for actor in [*workers, server]:
            ray.kill(actor)
        if started_here:
            ray.shutdown()
    return min(steps, config.total_steps)
