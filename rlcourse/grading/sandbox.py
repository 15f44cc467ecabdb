"""Run one untrusted notebook in a sandboxed child process and collect its functions' outputs.

Parent side (``run_in_sandbox``): copies the notebook into a fresh temporary folder, starts a
fresh Python (``python -I``) in its own session with a clean environment, and enforces a
wall-clock timeout. When the grader runs as root, the child drops to an unprivileged uid of its
job slot before any student code runs, and afterwards every process of that uid is killed and
reaped, so nothing the submission started survives.

Child side (``child_main``): applies resource limits (address space, file size, processes, CPU
time), imports what it needs while still privileged, replaces the lesson's reference
implementations with stubs, drops privileges, runs the notebook's code cells in an IPython shell
(check cells and cells tagged ``grading-skip`` are skipped), tells the parent it is ready, and
only then reads the cases from its standard input. It answers with one JSON line per case on a
dedicated pipe. The parent never trusts these lines: it parses them strictly, computes the
expected outputs itself and compares (see ``rlcourse.grading.grade``). Nothing is unpickled.

The protocol on the result pipe, one JSON object per line::

    {"type": "ready"}
    {"type": "missing", "exercise": NAME}                       # no such function
    {"type": "case", "exercise": NAME, "case": I, "output": PLAIN}
    {"type": "case", "exercise": NAME, "case": I, "error": KIND, "message": TEXT}
    {"type": "done"}
"""

from __future__ import annotations

import ast
import contextlib
import ctypes
import json
import os
import pwd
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

# Kinds of per-case errors the child may report (anything else is malformed).
CASE_ERRORS = ("not_implemented", "wrong_output", "error", "memory_limit")
# Run-level outcomes of a sandboxed notebook.
OK, TIMEOUT, OUTPUT_LIMIT, MEMORY_LIMIT, CRASHED = (
    "ok", "timeout", "output_limit", "memory_limit", "crashed")

PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the folder holding the rlcourse package
SANDBOX_UID_BASE = 100_000
MAX_JOBS = 64
# Each grader process takes its own block of MAX_JOBS uids (by its pid), so two graders on one
# machine never share a uid, and neither's clean-up kills the other's sandboxes.
_UID_BLOCKS = 16_384
_MAX_MESSAGE = 400
_PR_SET_PDEATHSIG, _PR_SET_DUMPABLE, _PR_SET_CHILD_SUBREAPER, _PR_SET_NO_NEW_PRIVS = 1, 4, 36, 38


@dataclass(frozen=True)
class SandboxLimits:
    """Resource limits of one sandboxed notebook.

    Attributes:
        memory_bytes: address-space limit (RLIMIT_AS and RLIMIT_DATA). Importing torch and
            IPython needs about 0.8 GiB of address space; 4 GiB leaves room for the lessons.
        max_processes: processes and threads the sandbox uid may have (RLIMIT_NPROC); when
            the grader is not root it is added to what the user already runs.
        max_output_bytes: size of the captured standard output and error, and of any file
            the submission writes (RLIMIT_FSIZE); exceeding it ends the run (output_limit),
            so it must exceed what an honest notebook saves (checkpoints, videos).
        max_result_bytes: most bytes read from the result pipe.
    """

    memory_bytes: int = 4 * 2**30
    max_processes: int = 128
    max_output_bytes: int = 64 * 2**20
    max_result_bytes: int = 32 * 2**20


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


# --------------------------------------------------------------------------------------------
# Parent side
# --------------------------------------------------------------------------------------------

_active_lock = threading.Lock()
_active_harness_pids: set[int] = set()


def become_subreaper() -> bool:
    """Make this process adopt orphaned descendants so it can reap them (Linux only).

    Some init processes (in containers) never reap orphans, and a zombie still counts against
    the sandbox uid's process limit; adopting the orphans lets ``_reap_sandbox_zombies`` clean
    them up. Returns False where it is not supported.
    """
    return _prctl(_PR_SET_CHILD_SUBREAPER, 1)


def privileges_can_be_dropped() -> bool:
    """True when grading runs as root and an unprivileged uid could still use the course.

    The virtual environment and the repository must sit below folders that others may enter
    (packages read their own data files by path, which no descriptor trick can redirect).
    When they do not, for example a clone inside a 0700 ``/root``, submissions run under
    the grader's own uid with the resource limits only, and ``grade`` says so.
    """
    if os.geteuid() != 0:
        return False
    repository = str(Path(__file__).resolve().parents[2])
    return all(_enterable_by_others(path) for path in {sys.prefix, repository})


def sandbox_uid(slot: int) -> int | None:
    """The unprivileged uid of job slot ``slot`` when privileges can be dropped, else None.

    Uids that belong to a real account are skipped, so no real user's processes get killed.
    """
    if not privileges_can_be_dropped():
        return None
    if not 0 <= slot < MAX_JOBS:
        raise ValueError(f"slot must lie in 0..{MAX_JOBS - 1}, got {slot}")
    uid = SANDBOX_UID_BASE + (os.getpid() % _UID_BLOCKS) * MAX_JOBS + slot
    while _uid_has_account(uid):
        uid += _UID_BLOCKS * MAX_JOBS  # past every block: still unique
    return uid


def _uid_has_account(uid: int) -> bool:
    try:
        pwd.getpwuid(uid)
    except KeyError:
        return False
    return True


def run_in_sandbox(notebook_bytes: bytes, notebook_name: str, lesson: str,
                   cases: dict[str, list[dict[str, Any]]], timeout: float,
                   limits: SandboxLimits, uid: int | None) -> SandboxOutcome:
    """Execute a notebook in a fresh sandboxed child and collect its outputs for ``cases``.

    Args:
        notebook_bytes: the submitted notebook (already checked to be a notebook).
        notebook_name: file name for its temporary copy.
        lesson: lesson whose exercises are graded (their references are stubbed in the child).
        cases: for each exercise name, the list of case inputs (plain data); sent to the child
            only after all its cells ran.
        timeout: wall-clock seconds for the whole run (cells and cases).
        limits: resource limits.
        uid: the unprivileged uid to run as (the grader must be root), or None.
    """
    grader_tmp = Path(tempfile.mkdtemp(prefix="rlcourse-grade-"))
    try:
        return _run(grader_tmp, notebook_bytes, notebook_name, lesson, cases, timeout, limits,
                    uid)
    finally:
        if uid is not None:
            kill_all_processes_of(uid)
            _remove_files_of(uid)
        shutil.rmtree(grader_tmp, ignore_errors=True)


def _run(grader_tmp: Path, notebook_bytes: bytes, notebook_name: str, lesson: str,
         cases: dict[str, list[dict[str, Any]]], timeout: float, limits: SandboxLimits,
         uid: int | None) -> SandboxOutcome:
    # grader_tmp is private except for traversal, so the child reaches only its own workdir;
    # logs stay private and are written through descriptors the parent opened.
    os.chmod(grader_tmp, 0o711)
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
              "nproc": _nproc_limit(limits, uid)}
    read_end, write_end = os.pipe()
    config["result_fd"] = write_end
    env = {"PATH": "/usr/local/bin:/usr/bin:/bin", "HOME": str(workdir),
           "TMPDIR": str(workdir), "MPLCONFIGDIR": str(workdir / ".matplotlib"),
           "IPYTHONDIR": str(workdir / ".ipython"), "MPLBACKEND": "Agg", "RLCOURSE_QUICK": "1",
           "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "LANG": "C.UTF-8",
           "TERM": "dumb"}
    boot = ("import sys; sys.path.insert(0, sys.argv[1]); "
            "from rlcourse.grading.sandbox import child_main; child_main(sys.argv[2])")
    with open(logs / "stdout", "wb") as stdout, open(logs / "stderr", "wb") as stderr:
        try:
            proc = subprocess.Popen(
                [sys.executable, "-I", "-c", boot, str(PACKAGE_ROOT), json.dumps(config)],
                stdin=subprocess.PIPE, stdout=stdout, stderr=stderr, cwd=workdir, env=env,
                pass_fds=(write_end,), start_new_session=True, close_fds=True)
        finally:
            os.close(write_end)
        with _active_lock:
            _active_harness_pids.add(proc.pid)
        try:
            outcome = _supervise(proc, read_end, cases, timeout, limits, uid)
        finally:
            with _active_lock:
                _active_harness_pids.discard(proc.pid)
    outcome.stderr_tail = _tail(logs / "stderr")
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
               timeout: float, limits: SandboxLimits, uid: int | None) -> SandboxOutcome:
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
    # Kill the process group while the (possibly zombie) leader still holds the group id,
    # so the id cannot have been reused; then everything of the uid, then reap the leader.
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    if uid is not None:
        kill_all_processes_of(uid, spare=proc.pid)
    returncode = proc.wait()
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
    reports = {name: {"missing": False, "cases": {}, "malformed": None} for name in cases}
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
            report["cases"][item["case"]] = (item["error"], item["message"][:_MAX_MESSAGE])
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


def _nproc_limit(limits: SandboxLimits, uid: int | None) -> int:
    if uid is not None:
        return limits.max_processes
    # Without root the limit counts every process and thread of the grader's own user.
    return _count_tasks_of(os.getuid()) + limits.max_processes


def _proc_entries() -> list[int]:
    return [int(name) for name in os.listdir("/proc") if name.isdigit()] \
        if os.path.isdir("/proc") else []


def _proc_status(pid: int) -> dict[str, str]:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return {}
    return dict(line.split(":\t", 1) for line in text.splitlines() if ":\t" in line)


def _count_tasks_of(uid: int) -> int:
    total = 0
    for pid in _proc_entries():
        status = _proc_status(pid)
        if status.get("Uid", "").split()[:1] == [str(uid)]:
            total += int(status.get("Threads", "1"))
    return total


def _pids_of(uid: int) -> list[int]:
    return [pid for pid in _proc_entries()
            if _proc_status(pid).get("Uid", "").split()[:1] == [str(uid)]]


def kill_all_processes_of(uid: int, spare: int | None = None, patience: float = 5.0) -> bool:
    """SIGKILL every process of ``uid`` and reap the zombies adopted by this process.

    A forked helper switches to ``uid`` and calls ``kill(-1, SIGKILL)``, which reaches every
    process that uid may signal, i.e. exactly its own (and not the helper). This also catches
    processes that left the session with ``setsid``. Repeated until none remains (a fork bomb
    may fork during a sweep, but its process limit bounds it). ``spare`` is our own direct
    child, reaped by its ``Popen``. Returns True when no process of ``uid`` is left.
    """
    end = time.monotonic() + patience
    while True:
        pid = os.fork()
        if pid == 0:  # the helper: only async-signal-safe-ish calls, then _exit
            try:
                os.setgroups([])
                os.setresgid(uid, uid, uid)
                os.setresuid(uid, uid, uid)
                os.kill(-1, signal.SIGKILL)
            except BaseException:
                os._exit(1)
            os._exit(0)
        os.waitpid(pid, 0)
        _reap_sandbox_zombies(uid)
        left = [p for p in _pids_of(uid) if p != spare]
        if not left or time.monotonic() > end:
            return not left
        time.sleep(0.02)


def _reap_sandbox_zombies(uid: int) -> None:
    """Reap zombies of ``uid`` that were reparented to us (we are a subreaper).

    Only processes of the sandbox uid that are not one of our own harness children are
    reaped, so no ``Popen`` of this process loses its exit status.
    """
    me = os.getpid()
    for pid in _proc_entries():
        with _active_lock:
            if pid in _active_harness_pids:
                continue
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2:].split()
        if len(fields) > 1 and fields[0] == "Z" and int(fields[1]) == me \
                and _proc_status(pid).get("Uid", "").split()[:1] == [str(uid)]:
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, os.WNOHANG)


def _remove_files_of(uid: int) -> None:
    """Remove what ``uid`` left in the shared temporary folders, so the next job starts clean."""
    for folder in ("/tmp", "/var/tmp", "/dev/shm"):
        try:
            entries = list(os.scandir(folder))
        except OSError:
            continue
        for entry in entries:
            try:
                if entry.stat(follow_symlinks=False).st_uid != uid:
                    continue
                if entry.is_dir(follow_symlinks=False):
                    shutil.rmtree(entry.path, ignore_errors=True)
                else:
                    os.unlink(entry.path)
            except OSError:
                pass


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


def _prctl(option: int, value: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(option, value, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


# --------------------------------------------------------------------------------------------
# Child side: runs inside the sandboxed process
# --------------------------------------------------------------------------------------------

# Standard-library modules never imported on a notebook's behalf (side effects on import).
_NEVER_PRELOAD = {"antigravity", "this", "idlelib", "tkinter", "turtle", "turtledemo",
                  "webbrowser", "pydoc", "ensurepip", "venv", "lib2to3"}


def child_main(config_json: str) -> None:
    """Entry point of the sandboxed child (started by ``run_in_sandbox``); never returns."""
    import resource

    config = json.loads(config_json)
    limits = config["limits"]
    # Soft = hard: the student cannot raise them again (and root here lacks CAP_SYS_RESOURCE).
    for which, value in ((resource.RLIMIT_AS, limits["memory_bytes"]),
                         (resource.RLIMIT_DATA, limits["memory_bytes"]),
                         (resource.RLIMIT_FSIZE, limits["max_output_bytes"]),
                         (resource.RLIMIT_NPROC, config["nproc"]),
                         (resource.RLIMIT_CORE, 0),
                         (resource.RLIMIT_NOFILE, 1024),
                         (resource.RLIMIT_CPU, int(config["timeout"] * 2) + 30)):
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(which, (value, value))
    # Python ignores SIGXFSZ (writes then fail one by one); the default action ends the run
    # at the first write past the output limit, which the parent reports as output_limit.
    signal.signal(signal.SIGXFSZ, signal.SIG_DFL)
    result_fd = config["result_fd"]
    # The cases arrive on stdin after the cells ran; cells see an empty stdin instead.
    cases_fd = os.dup(0)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    with contextlib.suppress(OSError):
        os.nice(5)

    # Everything the harness needs is imported while still privileged: after the drop the
    # interpreter's own folders may be unreadable (e.g. a Python under a 0700 /root).
    import numpy  # noqa: F401
    import torch  # noqa: F401

    from rlcourse.exercises import exercises_for_lesson
    from rlcourse.exercises.spec import WrongOutput

    exercises = exercises_for_lesson(config["lesson"])
    sources = _cells_to_run(config["notebook"])
    _preload_stdlib(sources)
    shell_class = _shell_class()
    _stub_references(exercises)
    reach_stdlib = _keep_stdlib_reachable() if config["uid"] is not None else None
    _drop_privileges(config["uid"])
    if reach_stdlib:
        reach_stdlib()
    os.chdir(config["workdir"])
    shell = _make_shell(shell_class)  # after the drop, so its files belong to the sandbox uid
    sys.path.insert(0, config["workdir"])  # as in Jupyter: modules next to the notebook

    harness_pid = os.getpid()
    for source in sources:
        try:
            shell.run_cell(source, store_history=False)
        except BaseException:  # noqa: B036  (a cell may raise anything, even SystemExit)
            pass
        if os.getpid() != harness_pid:
            os._exit(0)  # a process the notebook forked: it must not grade anything
        with contextlib.suppress(Exception):
            sys.stdout.flush()

    send = _line_sender(result_fd)
    send({"type": "ready"})
    cases = json.loads(_read_all(cases_fd))
    for exercise in exercises:
        fn = shell.user_ns.get(exercise.name)
        if not callable(fn):
            send({"type": "missing", "exercise": exercise.name})
            continue
        for index, inputs in enumerate(cases.get(exercise.name, [])):
            send(_run_one_case(exercise, fn, inputs, index, WrongOutput))
    send({"type": "done"})
    os._exit(0)  # skip atexit handlers and threads the notebook may have registered


def _run_one_case(exercise: Any, fn: Any, inputs: dict[str, Any], index: int,
                  wrong_output: type[Exception]) -> dict[str, Any]:
    line: dict[str, Any] = {"type": "case", "exercise": exercise.name, "case": index}
    try:
        output = exercise.call(fn, inputs)
        json.dumps(output, allow_nan=True)  # fail here, not when sending
        line["output"] = output
        return line
    except NotImplementedError:
        kind, message = "not_implemented", f"{exercise.name} is not implemented yet"
    except wrong_output as error:
        kind, message = "wrong_output", _describe(error, with_type=False)
    except MemoryError:
        kind, message = "memory_limit", f"{exercise.name} ran out of memory"
    except BaseException as error:  # noqa: B036  (student code may raise SystemExit too)
        kind, message = "error", f"{exercise.name} raised {_describe(error)}"
        if "can't allocate memory" in message:
            kind = "memory_limit"
    line.update(error=kind, message=message[:_MAX_MESSAGE])
    return line


def _describe(error: BaseException, with_type: bool = True) -> str:
    try:
        text = str(error)
    except BaseException:  # noqa: B036  (a student's exception with a broken __str__)
        text = "<unprintable>"
    return f"{type(error).__name__}: {text}" if with_type else text


def _line_sender(fd: int) -> Any:
    write = os.write

    def send(item: dict[str, Any]) -> None:
        data = (json.dumps(item, allow_nan=True) + "\n").encode()
        while data:
            data = data[write(fd, data):]

    return send


def _read_all(fd: int) -> bytes:
    chunks = []
    while True:
        chunk = os.read(fd, 1 << 16)
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)


def _cells_to_run(notebook_path: str) -> list[str]:
    """Sources of the code cells to execute: not the check cells, not ``grading-skip``."""
    with open(notebook_path, encoding="utf-8") as f:
        notebook = json.load(f)
    sources = []
    for cell in notebook.get("cells", []):
        if not isinstance(cell, dict) or cell.get("cell_type") != "code":
            continue
        metadata = cell.get("metadata") if isinstance(cell.get("metadata"), dict) else {}
        nbgrader = metadata.get("nbgrader") if isinstance(metadata.get("nbgrader"), dict) else {}
        tags = metadata.get("tags") if isinstance(metadata.get("tags"), list) else []
        if nbgrader.get("grade") is True or "grading-skip" in tags:
            continue
        source = cell.get("source", "")
        sources.append("".join(source) if isinstance(source, list) else str(source))
    return sources


def parse_cell(source: str) -> ast.Module | None:
    """The syntax tree of a code cell, IPython magics (``%``, ``!`` lines) left out; None when
    the cell is not valid Python (a student's syntax error must not stop the grader)."""
    text = "\n".join("" if line.lstrip().startswith(("%", "!")) else line
                     for line in source.splitlines())
    try:
        return ast.parse(text)
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        return None


def _preload_stdlib(sources: list[str]) -> None:
    """Import, while privileged, the standard-library modules the notebook names.

    Installed packages stay readable after the privilege drop (they live in the virtual
    environment), but the standard library may not. Only standard-library modules are
    imported, so no third-party import side effect runs with privileges.
    """
    import importlib

    names: set[str] = {"timeit", "statistics", "fractions", "decimal", "pprint", "heapq",
                       "bisect", "csv", "copy", "dataclasses", "textwrap", "string",
                       "collections.abc", "concurrent.futures", "multiprocessing"}
    for source in sources:
        tree = parse_cell(source)
        if tree is None:
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names.add(node.module)
                names.update(f"{node.module}.{alias.name}" for alias in node.names)
    for name in sorted(names):
        top = name.split(".")[0]
        if top in sys.stdlib_module_names and top not in _NEVER_PRELOAD:
            with contextlib.suppress(Exception):
                importlib.import_module(name)


def _keep_stdlib_reachable() -> Any:
    """Keep the interpreter's own folders importable after the privilege drop.

    When they sit below a folder others cannot enter (a Python installed under a 0700
    ``/root``), a directory descriptor opened now, while privileged, stays usable: paths
    through ``/proc/self/fd/N`` skip the permission checks of the folders above it. Returns
    the function to call after the drop, which moves ``sys.path`` and the ``__path__`` of
    loaded packages onto those descriptors; None when nothing needs it.
    """
    # Only the interpreter's folders: the environment and the course must already be enterable
    # (``privileges_can_be_dropped``), since packages also read data files by path.
    prefixes = {p for prefix in {sys.base_prefix, sys.base_exec_prefix}
                for p in (prefix, os.path.realpath(prefix))}
    opened = [(prefix, os.open(prefix, os.O_RDONLY | os.O_DIRECTORY))
              for prefix in sorted(prefixes, key=len, reverse=True)
              if os.path.isdir(prefix) and not _enterable_by_others(prefix)]
    if not opened or not os.path.isdir("/proc/self/fd"):
        return None

    def move(path: str) -> str:
        for prefix, fd in opened:
            if path == prefix or path.startswith(prefix + os.sep):
                return f"/proc/self/fd/{fd}{path[len(prefix):]}"
        return path

    def apply() -> None:
        # A credential change makes /proc/self root-owned; dumpable gives it back to us.
        _prctl(_PR_SET_DUMPABLE, 1)
        sys.path[:] = [move(p) for p in sys.path]
        for module in list(sys.modules.values()):
            paths = getattr(module, "__path__", None)
            if isinstance(paths, list):
                paths[:] = [move(p) for p in paths]
        sys.path_importer_cache.clear()

    return apply


def _enterable_by_others(path: str) -> bool:
    import stat

    current = Path(path).resolve()
    for folder in [current, *current.parents]:
        try:
            if not folder.stat().st_mode & stat.S_IXOTH:
                return False
        except OSError:
            return False
    return True


def _shell_class() -> Any:
    from IPython.core.interactiveshell import InteractiveShell

    class GradingShell(InteractiveShell):
        """A plain IPython shell (magics work) without a GUI event loop."""

        def enable_gui(self, gui: str | None = None) -> None:  # %matplotlib inline needs it
            return None

    return GradingShell


def _make_shell(shell_class: Any) -> Any:
    from traitlets.config import Config

    config = Config()
    config.HistoryManager.enabled = False  # no sqlite file, no history thread
    config.InteractiveShell.colors = "nocolor"
    return shell_class.instance(config=config)


def _stub_references(exercises: list[Any]) -> None:
    """Make the lesson's reference implementations unusable for the notebook.

    The function objects' code is replaced, so every alias (module attributes, re-exports,
    default arguments, the exercise specs) raises; module attributes are replaced as well.
    The child never needs the references: the parent computes the expected outputs.
    """
    for exercise in exercises:
        reference = exercise.reference
        name = exercise.name

        def stub(*args: Any, __name: str = name, **kwargs: Any) -> Any:
            raise RuntimeError(f"the reference {__name} is not available while grading: "
                               "write your own")

        with contextlib.suppress(AttributeError, TypeError, ValueError):
            reference.__code__ = stub.__code__
            reference.__defaults__ = stub.__defaults__
            reference.__kwdefaults__ = stub.__kwdefaults__
        for module in list(sys.modules.values()):
            if not getattr(module, "__name__", "").startswith("rlcourse"):
                continue
            for attribute, value in list(vars(module).items()):
                if value is reference:
                    setattr(module, attribute, stub)
        object.__setattr__(exercise, "reference", stub)


def _drop_privileges(uid: int | None) -> None:
    """Switch to the sandbox uid (all of real, effective and saved ids; no groups)."""
    if uid is not None:
        os.setgroups([])
        os.setresgid(uid, uid, uid)
        os.setresuid(uid, uid, uid)
        if os.getuid() != uid or os.geteuid() != uid:
            os._exit(70)
    _prctl(_PR_SET_NO_NEW_PRIVS, 1)  # setuid programs cannot give privileges back
    # Die with the grader; set after the drop because a credential change clears it.
    _prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
