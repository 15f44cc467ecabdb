"""The grader's clean-up after its sandboxes: per-job uids, killing and reaping, leftover files.

As root each job runs under its own unprivileged uid (``sandbox_uid``, ``free_uid``); after the
job every process of that uid is killed (``kill_all_processes_of``) and what it left in the
shared temporary folders is removed (``remove_files_of``). The grader makes itself a subreaper
(``become_subreaper``, ``adopting_orphans``), so that the orphaned zombies of killed sandboxes
and the inits of finished bubblewrap sandboxes come to it and are reaped here
(``reap_namespace_init``), never the grader's own ``Popen`` children (``harness_child``).
Processes are read from ``/proc``. This runs in the grader only, never inside a sandbox.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import pwd
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from rlcourse.grading.sandbox_common import enterable_by_others, prctl, prctl_get

SANDBOX_UID_BASE = 100_000
MAX_JOBS = 64
# Each grader process takes its own block of MAX_JOBS uids (by its pid), so two graders on one
# machine never share a uid, and neither's clean-up kills the other's sandboxes.
_UID_BLOCKS = 16_384
_PR_SET_CHILD_SUBREAPER, _PR_GET_CHILD_SUBREAPER = 36, 37

# The grader's own ``Popen`` children (``harness_child``): no reaper here may take their exit
# status from them.
_active_lock = threading.Lock()
_active_harness_pids: set[int] = set()


@contextlib.contextmanager
def harness_child(pid: int) -> Any:
    """Within the block ``pid``, a ``Popen`` child of this grader, is left to its ``Popen``:
    no reaper here takes its exit status."""
    with _active_lock:
        _active_harness_pids.add(pid)
    try:
        yield
    finally:
        with _active_lock:
            _active_harness_pids.discard(pid)


def become_subreaper() -> bool:
    """Make this process adopt orphaned descendants so it can reap them (Linux only).

    Some init processes (in containers) never reap orphans, and a zombie still counts against
    the sandbox uid's process limit; adopting the orphans lets ``_reap_sandbox_zombies`` clean
    them up. Returns False where it is not supported.
    """
    return prctl(_PR_SET_CHILD_SUBREAPER, 1)


@contextlib.contextmanager
def adopting_orphans() -> Any:
    """Within the block this process is a subreaper (``become_subreaper``); then as before.

    bwrap's monitor exits as soon as the sandbox's init reports the exit status, before the
    init itself is reaped; the orphaned init then comes to us and ``reap_namespace_init``
    reaps it, instead of leaving a zombie where the machine's init does not reap.
    """
    before = ctypes.c_int(0)
    known = prctl_get(_PR_GET_CHILD_SUBREAPER, before)
    become_subreaper()
    try:
        yield
    finally:
        _reap_stray_inits()
        if known and not before.value:
            prctl(_PR_SET_CHILD_SUBREAPER, 0)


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
    return all(enterable_by_others(path) for path in {sys.prefix, repository})


def sandbox_uid(slot: int) -> int | None:
    """The unprivileged uid of job slot ``slot`` when privileges can be dropped, else None.

    Uids that belong to a real account are skipped, so no real user's processes get killed.
    """
    if not privileges_can_be_dropped():
        return None
    if not 0 <= slot < MAX_JOBS:
        raise ValueError(f"slot must lie in 0..{MAX_JOBS - 1}, got {slot}")
    return free_uid(slot)


def free_uid(slot: int) -> int:
    """The uid of job slot ``slot`` in this grader's block, past any uid with an account."""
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


def _stat_fields(pid: int) -> tuple[str, list[str]] | None:
    """(command name, the fields after it) of ``/proc/PID/stat``, or None when gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.find("(") + 1:text.rfind(")")], text[text.rfind(")") + 2:].split()


def parent_of(pid: int) -> int | None:
    """The parent pid of ``pid``, or None when it is gone."""
    found = _stat_fields(pid)
    return int(found[1][1]) if found and len(found[1]) > 1 else None


def _reap_stray_inits() -> None:
    """Reap every sandbox init that came to us as a zombie after its job was done with it."""
    me = os.getpid()
    for pid in _proc_entries():
        found = _stat_fields(pid)
        with _active_lock:
            ours = pid not in _active_harness_pids
        if ours and found and found[0] == "bwrap" and len(found[1]) > 1 \
                and found[1][0] == "Z" and found[1][1] == str(me):
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, os.WNOHANG)


def reap_namespace_init(pid: int, patience: float = 60.0) -> None:
    """Wait until the job's namespace init ``pid`` has exited, and reap it if it is ours.

    The kernel kills the rest of the namespace before the init's own exit completes, so once
    it is a zombie (or gone) no process of the job is left. bwrap's monitor does not wait for
    that, so the init may still be exiting, and then it is an orphan: adopted by this process
    (``adopting_orphans``), it is reaped here. The pid is checked to still be a bwrap process
    (not reused) and not one of our own ``Popen`` children.
    """
    end = time.monotonic() + patience
    while time.monotonic() < end:
        found = _stat_fields(pid)
        if found is None or found[0] != "bwrap" or len(found[1]) < 2:
            return
        state, parent = found[1][0], int(found[1][1])
        if state in ("Z", "X"):
            with _active_lock:
                ours = parent == os.getpid() and pid not in _active_harness_pids
            if ours:
                with contextlib.suppress(ChildProcessError):
                    os.waitpid(pid, os.WNOHANG)
            return
        time.sleep(0.01)


def _proc_entries() -> list[int]:
    return [int(name) for name in os.listdir("/proc") if name.isdigit()] \
        if os.path.isdir("/proc") else []


def _proc_status(pid: int) -> dict[str, str]:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return {}
    return dict(line.split(":\t", 1) for line in text.splitlines() if ":\t" in line)


def count_tasks_of(uid: int) -> int:
    """How many processes and threads ``uid`` runs now."""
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


def remove_files_of(uid: int) -> None:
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
