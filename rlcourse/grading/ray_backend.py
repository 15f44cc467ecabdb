"""``rlcourse grade --backend ray``: each notebook is a Ray task, graded on a worker.

The driver (``grade``) reads the submissions and sends each notebook's bytes, its lesson, its
points and the seed; the worker builds the cases and the expected outputs, runs the notebook in
the same sandbox as a local run and scores it, and sends back the result as JSON text, which
the driver writes to ``.partial/`` and assembles exactly as a local run does. The worker checks
the sandbox on its own node first (``check_sandbox``, once per worker process): where it does
not work, the task is refused and the batch fails with the node's reason, never graded
without the sandbox. Every worker process is its own grader process, so its job uid (slot 0
of the uid block of its pid, as root) is its own.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from typing import Any

from rlcourse.grading import sandbox

_isolations: dict[str, sandbox.Isolation | str] = {}


def _worker_isolation(kind: str) -> sandbox.Isolation | str:
    """This worker's isolation of ``kind``, or why it cannot have one (checked once)."""
    if kind not in _isolations:
        try:
            _isolations[kind] = sandbox.check_sandbox(kind)
        except sandbox.SandboxUnavailable as error:
            _isolations[kind] = str(error)
    return _isolations[kind]


def grade_on_worker(task: dict[str, Any], kind: str) -> dict[str, str]:
    """Grade one notebook on this worker: ``{"result": json}``, or ``{"refused": why}``."""
    from rlcourse.grading.grade import grade_submission

    isolation = _worker_isolation(kind)
    if isinstance(isolation, str):
        return {"refused": f"node {socket.gethostname()}: the {kind} sandbox does not work "
                           f"there: {isolation}"}
    if os.geteuid() == 0:
        sandbox.become_subreaper()
    with sandbox.adopting_orphans():
        return {"result": grade_submission(task, isolation, 0)}


def run_on_ray(tasks: list[dict[str, Any]], kind: str, address: str | None, cpus: int,
               done: Callable[[int, str], None]) -> None:
    """Grade ``tasks`` on Ray (joining ``address``, or a local instance of ``cpus`` CPUs),
    calling ``done(index, result_json)`` as each finishes; ``SandboxUnavailable`` when a
    worker refuses, ``RuntimeError`` when Ray cannot start or a task fails."""
    try:
        import ray
    except ModuleNotFoundError:
        raise RuntimeError("--backend ray needs Ray: pip install -e '.[distributed]'") from None
    from rlcourse.algos.a3c_ray import init_ray

    if not tasks:
        return
    started_here = not ray.is_initialized()
    if started_here:
        try:
            init_ray(address, cpus)
        except (ConnectionError, RuntimeError, ValueError) as error:
            raise RuntimeError(f"cannot start or join Ray (address {address or 'local'}): "
                               f"{error}") from None
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(grade_on_worker)
        in_flight = max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
        waiting = list(range(len(tasks)))
        pending: dict[Any, int] = {}
        while waiting or pending:
            while waiting and len(pending) < in_flight:
                index = waiting.pop(0)
                pending[remote.remote(tasks[index], kind)] = index
            finished, _ = ray.wait(list(pending), num_returns=1)
            for reference in finished:
                index = pending.pop(reference)
                try:
                    answer = ray.get(reference)
                except Exception as error:  # noqa: BLE001  (Ray wraps the task's error)
                    raise RuntimeError(f"grading {tasks[index]['source']} on Ray failed: "
                                       f"{error}") from None
                if "refused" in answer:
                    raise sandbox.SandboxUnavailable(answer["refused"])
                done(index, answer["result"])
    finally:
        if started_here:
            ray.shutdown()
