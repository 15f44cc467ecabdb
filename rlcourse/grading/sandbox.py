"""Run one untrusted notebook in a sandboxed child process and collect its functions' outputs.

``run_in_sandbox`` copies the notebook into a fresh temporary folder and starts a fresh Python
(``python -I``) with a clean environment and a wall-clock timeout, inside a bubblewrap sandbox
(``rlcourse.grading.sandbox_bwrap``). When the sandbox's first process ends, the kernel ends
every other process of its PID namespace, so nothing the submission started survives the job;
as root, the child drops to an unprivileged uid of its job slot before any student code runs,
and afterwards every process of that uid is killed and reaped as well
(``rlcourse.grading.sandbox_reaper``). ``_supervise`` sends the cases once the cells ran, ends
the run at its deadline and parses the child's result lines strictly: the parent never trusts
them, it computes the expected outputs itself and compares (``rlcourse.grading.grade``).

The sandbox's modules, all in ``rlcourse.grading``:

- ``sandbox`` (this one): the parent, running one job and reading what came back;
- ``sandbox_bwrap``: bubblewrap: finding, probing and checking it, a job's command line;
- ``sandbox_reaper``: per-job uids, killing and reaping what a job left, and its files;
- ``sandbox_child``: what runs inside the sandbox (``child_main``); it imports nothing of the
  three above;
- ``sandbox_common``: what both sides share (the limits, the format of the result lines).

The names of the other modules that the grader uses are re-exported here (``__all__``), so
``rlcourse.grading.sandbox`` stays the one import of the grader's sandbox API.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rlcourse.grading.sandbox_bwrap import (
    BWRAP,
    NO_SANDBOX,
    PACKAGE_ROOT,
    Isolation,
    SandboxUnavailable,
    bwrap_arguments,
    check_sandbox,
    clean_line,
    read_child_pid,
)
from rlcourse.grading.sandbox_common import CASE_ERRORS, MAX_MESSAGE, SandboxLimits
from rlcourse.grading.sandbox_reaper import (
    MAX_JOBS,
    adopting_orphans,
    become_subreaper,
    count_tasks_of,
    free_uid,
    harness_child,
    kill_all_processes_of,
    parent_of,
    reap_namespace_init,
    remove_files_of,
    sandbox_uid,
)

__all__ = [
    "BWRAP", "CRASHED", "MAX_JOBS", "MEMORY_LIMIT", "NO_SANDBOX", "OK", "OUTPUT_LIMIT",
    "PACKAGE_ROOT", "TIMEOUT", "Isolation", "SandboxLimits", "SandboxOutcome",
    "SandboxUnavailable", "adopting_orphans", "become_subreaper", "check_sandbox", "job_uid",
    "run_in_sandbox",
]

# Run-level outcomes of a sandboxed notebook.
OK, TIMEOUT, OUTPUT_LIMIT, MEMORY_LIMIT, CRASHED = (
    "ok", "timeout", "output_limit", "memory_limit", "crashed")


@dataclass
class SandboxOutcome:
    """What came back from one sandboxed run.

    ``status`` is ``ok`` (the child reported ``done``), ``timeout``, ``output_limit``,
    ``memory_limit`` or ``crashed``; ``reports`` holds the strictly parsed result lines:
    ``reports[exercise]`` is ``{"missing": bool, "cases": {index: ("output", value) or
    (error kind, message)}, "malformed": message or None}``; ``malformed`` is set when a line
    could not be attributed to any exercise (then every exercise scores 0).
    """

    status: str
    message: str = ""
    reports: dict[str, dict[str, Any]] = field(default_factory=dict)
    malformed: str | None = None
    stderr_tail: str = ""


def job_uid(slot: int, isolation: Isolation) -> int | None:
    """The unprivileged uid job slot ``slot`` runs under with ``isolation``, or None."""
    if not isolation.per_job_uids:
        return None
    if isolation.kind == NO_SANDBOX:
        return sandbox_uid(slot)
    # Inside bwrap the course is reachable whatever folders lie above it.
    if not 0 <= slot < MAX_JOBS:
        raise ValueError(f"slot must lie in 0..{MAX_JOBS - 1}, got {slot}")
    return free_uid(slot)


def run_in_sandbox(notebook_bytes: bytes, notebook_name: str, lesson: str,
                   cases: dict[str, list[dict[str, Any]]], timeout: float,
                   limits: SandboxLimits, uid: int | None,
                   isolation: Isolation | None = None) -> SandboxOutcome:
    """Execute a notebook in a fresh sandboxed child and collect its outputs for ``cases``.

    Args:
        notebook_bytes: the submitted notebook (already checked to be a notebook).
        notebook_name: file name for its temporary copy.
        lesson: lesson whose exercises are graded (their references are stubbed in the child).
        cases: for each exercise name, the list of case inputs (plain data); sent to the child
            only after all its cells ran.
        timeout: wall-clock seconds for the whole run (cells and cases).
        limits: resource limits.
        uid: the unprivileged uid to run as (the grader must be root; see ``job_uid``), or
            None.
        isolation: from ``check_sandbox``; None runs without a sandbox (``NO_SANDBOX``).
    """
    isolation = isolation or Isolation(NO_SANDBOX)
    if isolation.kind == BWRAP and bool(uid is not None) != isolation.per_job_uids:
        raise ValueError("a per-job uid must be given exactly when the isolation uses them")
    grader_tmp = Path(tempfile.mkdtemp(prefix="rlcourse-grade-"))
    try:
        return _run(grader_tmp, notebook_bytes, notebook_name, lesson, cases, timeout, limits,
                    uid, isolation)
    finally:
        if uid is not None:
            kill_all_processes_of(uid)
            remove_files_of(uid)
        shutil.rmtree(grader_tmp, ignore_errors=True)


def _run(grader_tmp: Path, notebook_bytes: bytes, notebook_name: str, lesson: str,
         cases: dict[str, list[dict[str, Any]]], timeout: float, limits: SandboxLimits,
         uid: int | None, isolation: Isolation) -> SandboxOutcome:
    # Without bwrap, grader_tmp is private except for traversal, so a dropped uid reaches only
    # its own workdir. With bwrap the workdir is mounted into the sandbox, so grader_tmp stays
    # closed: nobody on the machine can reach what a submission leaves there (files a
    # submission owned by root marks setuid, for one). Logs are written through descriptors.
    bwrapped = isolation.kind == BWRAP
    os.chmod(grader_tmp, 0o700 if bwrapped else 0o711)
    workdir = grader_tmp / "work"
    workdir.mkdir(mode=0o700)
    logs = grader_tmp / "logs"
    logs.mkdir(mode=0o700)
    notebook_path = workdir / _safe_file_name(notebook_name)
    notebook_path.write_bytes(notebook_bytes)
    if uid is not None:
        kill_all_processes_of(uid)  # leftovers of an earlier, interrupted grader run
        for path in (workdir, notebook_path):
            os.chown(path, uid, uid)

    config = {"notebook": str(notebook_path), "workdir": str(workdir), "lesson": lesson,
              "uid": uid, "limits": asdict(limits), "timeout": timeout,
              "nproc": _nproc_limit(limits, uid, isolation)}
    read_end, write_end = os.pipe()
    config["result_fd"] = write_end
    info_read, info_write = os.pipe() if bwrapped else (None, None)
    env = {"PATH": "/usr/local/bin:/usr/bin:/bin", "HOME": str(workdir),
           "TMPDIR": str(workdir), "MPLCONFIGDIR": str(workdir / ".matplotlib"),
           "IPYTHONDIR": str(workdir / ".ipython"), "MPLBACKEND": "Agg", "RLCOURSE_QUICK": "1",
           "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "LANG": "C.UTF-8",
           "TERM": "dumb"}
    boot = ("import sys; sys.path.insert(0, sys.argv[1]); "
            "from rlcourse.grading.sandbox_child import child_main; child_main(sys.argv[2])")
    command = [sys.executable, "-I", "-c", boot, str(PACKAGE_ROOT), json.dumps(config)]
    pass_fds: tuple[int, ...] = (write_end,)
    if bwrapped:
        assert isolation.bwrap is not None and info_write is not None
        command = bwrap_arguments(isolation.bwrap, workdir, limits, uid is not None,
                                  info_fd=info_write) + ["--", *command]
        pass_fds += (info_write,)
    with open(logs / "stdout", "wb") as stdout, open(logs / "stderr", "wb") as stderr:
        try:
            proc = subprocess.Popen(
                command, stdin=subprocess.PIPE, stdout=stdout, stderr=stderr, cwd=workdir,
                env=env, pass_fds=pass_fds, start_new_session=True, close_fds=True)
        finally:
            os.close(write_end)
            if info_write is not None:
                os.close(info_write)
        try:
            with harness_child(proc.pid):
                outcome = _supervise(proc, read_end, cases, timeout, limits, uid, info_read)
        finally:
            if info_read is not None:
                os.close(info_read)
    outcome.stderr_tail = _tail(logs / "stderr")
    if bwrapped and outcome.status == CRASHED and outcome.stderr_tail.startswith("bwrap:"):
        # bwrap's own failure (the probe in check_sandbox makes this rare): say so.
        outcome.message = ("the sandbox could not start: "
                           + clean_line(outcome.stderr_tail.splitlines()[0]))
    sizes = [(logs / name).stat().st_size for name in ("stdout", "stderr")]
    if outcome.status == CRASHED and max(sizes) >= limits.max_output_bytes:
        outcome.status = OUTPUT_LIMIT
        outcome.message = f"the notebook printed more than {limits.max_output_bytes} bytes"
    if outcome.status == CRASHED and _looks_like_memory_failure(outcome.stderr_tail):
        outcome.status = MEMORY_LIMIT
        outcome.message = "the notebook ran out of memory: " + outcome.message
    return outcome


class _ResultReader(threading.Thread):
    """Reads the result pipe into lines, at most ``cap`` bytes; notes the ready line."""

    def __init__(self, fd: int, cap: int) -> None:
        super().__init__(daemon=True)
        self.fd, self.cap = fd, cap
        self.buffer = bytearray()
        self.too_much = False
        self.ready = threading.Event()
        self.finished = threading.Event()

    def run(self) -> None:
        try:
            while True:
                chunk = os.read(self.fd, 1 << 16)
                if not chunk:
                    break
                if len(self.buffer) + len(chunk) > self.cap:
                    self.too_much = True
                    break
                self.buffer += chunk
                if not self.ready.is_set() and b"\n" in self.buffer:
                    first = bytes(self.buffer.split(b"\n", 1)[0])
                    if _parse_line(first) == {"type": "ready"}:
                        self.ready.set()
        except OSError:
            pass
        finally:
            os.close(self.fd)
            self.finished.set()


def _supervise(proc: subprocess.Popen, read_end: int, cases: dict[str, list[dict[str, Any]]],
               timeout: float, limits: SandboxLimits, uid: int | None,
               info_fd: int | None = None) -> SandboxOutcome:
    """Wait for the run, send the cases once the cells ran, end it at the deadline.

    ``info_fd``: bwrap's info pipe (None without bwrap), which names the init of the job's
    PID namespace.
    """
    reader = _ResultReader(read_end, limits.max_result_bytes)
    reader.start()
    deadline = time.monotonic() + timeout
    cases_sent = False
    status, message = OK, ""
    while True:
        if _has_exited(proc.pid):
            break
        if reader.too_much:
            status, message = OUTPUT_LIMIT, "the notebook wrote too much to the result channel"
            break
        if time.monotonic() > deadline:
            phase = "while grading its functions" if cases_sent else "while running its cells"
            status, message = TIMEOUT, f"the notebook did not finish within {timeout:g} s ({phase})"
            break
        if reader.ready.is_set() and not cases_sent:
            # The cases exist only in the parent until the cells have run.
            threading.Thread(target=_send_cases, args=(proc, cases), daemon=True).start()
            cases_sent = True
        reader.ready.wait(0.05)
    init = read_child_pid(info_fd) if info_fd is not None else None
    if init is not None and parent_of(init) == proc.pid:
        # The namespace's init first: the kernel ends every process of the namespace with it,
        # and bwrap, still alive, reaps it (killing bwrap first would orphan it: a zombie
        # where the machine's init does not reap). Its own death kills it too, by
        # --die-with-parent, should bwrap be gone.
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(init, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(5)
    # Kill the process group while the (possibly zombie) leader still holds the group id,
    # so the id cannot have been reused; then everything of the uid, then reap the leader.
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    if uid is not None:
        kill_all_processes_of(uid, spare=proc.pid)
    returncode = proc.wait()
    if init is not None:
        reap_namespace_init(init)
    if info_fd is not None and 128 < returncode <= 128 + 64:
        returncode = 128 - returncode  # bwrap passes "killed by signal N" on as 128 + N
    reader.finished.wait(5)
    lines = bytes(reader.buffer).split(b"\n")
    outcome = _parse_results(lines, cases)
    if status == OK and not outcome.done:
        status, message = _classify_exit(returncode, cases_sent)
    if reader.too_much and status == OK:
        status, message = OUTPUT_LIMIT, "the notebook wrote too much to the result channel"
    return SandboxOutcome(status, message, outcome.reports, outcome.malformed)


def _send_cases(proc: subprocess.Popen, cases: dict[str, list[dict[str, Any]]]) -> None:
    try:
        assert proc.stdin is not None
        proc.stdin.write(json.dumps(cases).encode())
        proc.stdin.close()
    except (OSError, ValueError):
        pass  # the child died or closed its input: its problem, reported by its exit


def _has_exited(pid: int) -> bool:
    # WNOWAIT leaves the zombie in place, so the process group id stays valid until we reap.
    try:
        info = os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
    except ChildProcessError:
        return True
    return info is not None


def _classify_exit(returncode: int, cases_sent: bool) -> tuple[str, str]:
    phase = "while grading its functions" if cases_sent else "while running its cells"
    if returncode == -signal.SIGXFSZ:
        return OUTPUT_LIMIT, f"the notebook printed or wrote more than the output limit {phase}"
    if returncode == -signal.SIGXCPU:
        return TIMEOUT, f"the notebook used up its CPU time {phase}"
    if returncode < 0:
        name = signal.Signals(-returncode).name if -returncode in signal.valid_signals() \
            else str(-returncode)
        return CRASHED, f"the notebook's process was killed by {name} {phase}"
    return CRASHED, f"the notebook's process exited (exit code {returncode}) {phase}"


def _looks_like_memory_failure(stderr_tail: str) -> bool:
    return any(word in stderr_tail for word in ("MemoryError", "bad_alloc",
                                                "can't allocate memory", "Cannot allocate"))


@dataclass
class _Parsed:
    reports: dict[str, dict[str, Any]]
    malformed: str | None
    done: bool


def _parse_line(line: bytes) -> Any:
    try:
        return json.loads(line.decode("utf-8"))
    except (ValueError, RecursionError):
        return None


def _parse_results(lines: list[bytes], cases: dict[str, list[dict[str, Any]]]) -> _Parsed:
    """Parse the child's lines strictly: anything unexpected marks its exercise, or all."""
    reports: dict[str, dict[str, Any]] = {
        name: {"missing": False, "cases": {}, "malformed": None} for name in cases}
    malformed: str | None = None
    done = False
    if lines and lines[-1] == b"":
        lines = lines[:-1]  # the text after the last newline
    for number, raw in enumerate(lines):
        item = _parse_line(raw)
        if number == 0:
            if item != {"type": "ready"}:
                malformed = "the result channel did not start with the ready message"
            continue
        if done or not isinstance(item, dict) or item.get("type") not in ("missing", "case",
                                                                          "done"):
            malformed = malformed or f"unexpected line {number + 1} on the result channel"
            continue
        if item["type"] == "done":
            done = item == {"type": "done"}
            malformed = malformed if done else malformed or "malformed done message"
            continue
        name = item.get("exercise")
        if not isinstance(name, str) or name not in reports:
            malformed = malformed or f"line {number + 1} names no exercise being graded"
            continue
        report = reports[name]
        problem = _case_line_problem(item, report, len(cases[name]))
        if problem:
            report["malformed"] = report["malformed"] or problem
            continue
        if item["type"] == "missing":
            report["missing"] = True
        elif "output" in item:
            report["cases"][item["case"]] = ("output", item["output"])
        else:
            report["cases"][item["case"]] = (item["error"], item["message"][:MAX_MESSAGE])
    return _Parsed(reports, malformed, done and malformed is None)


def _case_line_problem(item: dict[str, Any], report: dict[str, Any], n_cases: int) -> str | None:
    if item["type"] == "missing":
        if set(item) != {"type", "exercise"} or report["cases"] or report["missing"]:
            return "contradictory report of a missing function"
        return None
    index = item.get("case")
    if type(index) is not int or not 0 <= index < n_cases:
        return "a result for a case that was not sent"
    if index in report["cases"] or report["missing"]:
        return f"two results for case {index}"
    if set(item) == {"type", "exercise", "case", "output"}:
        return None
    if (set(item) == {"type", "exercise", "case", "error", "message"}
            and item["error"] in CASE_ERRORS and isinstance(item["message"], str)):
        return None
    return f"a malformed result for case {index}"


def _nproc_limit(limits: SandboxLimits, uid: int | None,
                 isolation: Isolation | None = None) -> int:
    if uid is not None:
        return limits.max_processes
    if isolation is not None and isolation.kind == BWRAP and _nproc_counts_per_namespace():
        # Counted in the sandbox's own user namespace: its processes plus bwrap's init.
        return limits.max_processes + 1
    # Otherwise the limit counts every process and thread of the grader's own user.
    return count_tasks_of(os.getuid()) + limits.max_processes


def _nproc_counts_per_namespace() -> bool:
    """Since Linux 5.15 RLIMIT_NPROC counts a uid's processes per user namespace."""
    match = re.match(r"(\d+)\.(\d+)", os.uname().release)
    return match is not None and (int(match[1]), int(match[2])) >= (5, 15)


def _safe_file_name(name: str) -> str:
    cleaned = re.sub(r"[^A-Za-z0-9._-]", "_", name).lstrip(".")
    return cleaned or "submission.ipynb"


def _tail(path: Path, size: int = 4000) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(max(0, os.path.getsize(path) - size))
            return f.read().decode("utf-8", "replace")
    except OSError:
        return ""
