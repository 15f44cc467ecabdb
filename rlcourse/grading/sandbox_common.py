"""What both sides of the grading sandbox share: the limits, the result lines, a few helpers.

The grader (``rlcourse.grading.sandbox`` and the modules it uses) and the child that runs
inside the sandbox (``rlcourse.grading.sandbox_child``) meet only here. The child loads nothing
of the grader's code (bubblewrap, uids, the reaper, the supervision: none of it is needed in a
submission's process), so whatever both need lives in this module, which imports only a few
modules of the standard library.

The child's limits travel as ``dataclasses.asdict(SandboxLimits(...))`` in its JSON
configuration. Its answers come back on a dedicated pipe, one JSON object per line::

    {"type": "ready"}
    {"type": "missing", "exercise": NAME}                       # no such function
    {"type": "case", "exercise": NAME, "case": I, "output": PLAIN}
    {"type": "case", "exercise": NAME, "case": I, "error": KIND, "message": TEXT}
    {"type": "done"}

``KIND`` is one of ``CASE_ERRORS`` and ``TEXT`` at most ``MAX_MESSAGE`` characters. The parent
never trusts these lines: it parses them strictly (``rlcourse.grading.sandbox``), computes the
expected outputs itself and compares (``rlcourse.grading.grade``). Nothing is unpickled.
"""

from __future__ import annotations

import ast
import ctypes
import stat
import sys
from dataclasses import dataclass
from pathlib import Path

# Kinds of per-case errors the child may report (anything else is malformed).
CASE_ERRORS = ("not_implemented", "wrong_output", "error", "memory_limit")

# The longest message of one case that the parent keeps (the child cuts its own there too).
MAX_MESSAGE = 400


@dataclass(frozen=True)
class SandboxLimits:
    """Resource limits of one sandboxed notebook.

    Attributes:
        memory_bytes: address-space limit (RLIMIT_AS and RLIMIT_DATA). Importing torch and
            IPython needs about 0.8 GiB of address space; 4 GiB leaves room for the lessons.
        max_processes: processes and threads the sandbox may have (RLIMIT_NPROC): those of
            the job's uid as root; in bwrap's user namespace those of the namespace (Linux
            5.15 and later; before, and with ``--sandbox none`` without root, it is added to
            what the grader's user already runs).
        max_output_bytes: size of the captured standard output and error, and of any file
            the submission writes (RLIMIT_FSIZE); exceeding it ends the run (output_limit),
            so it must exceed what an honest notebook saves (checkpoints, videos). It is also
            the size of the sandbox's private in-memory ``/tmp`` and ``/dev/shm``.
        max_result_bytes: most bytes read from the result pipe.
    """

    memory_bytes: int = 4 * 2**30
    max_processes: int = 128
    max_output_bytes: int = 64 * 2**20
    max_result_bytes: int = 32 * 2**20


def parse_cell(source: str) -> ast.Module | None:
    """The syntax tree of a code cell, IPython magics (``%``, ``!`` lines) left out; None when
    the cell is not valid Python (a student's syntax error must not stop the grader)."""
    text = "\n".join("" if line.lstrip().startswith(("%", "!")) else line
                     for line in source.splitlines())
    try:
        return ast.parse(text)
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        return None


def enterable_by_others(path: str) -> bool:
    """True when every folder from ``path`` up to ``/`` may be entered by any uid."""
    current = Path(path).resolve()
    for folder in [current, *current.parents]:
        try:
            if not folder.stat().st_mode & stat.S_IXOTH:
                return False
        except OSError:
            return False
    return True


def prctl_get(option: int, into: ctypes.c_int) -> bool:
    """Linux's ``prctl(option, &into)``, which reads a setting into ``into``; False where it
    fails or is not Linux."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(option, ctypes.byref(into), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def prctl(option: int, value: int) -> bool:
    """Linux's ``prctl(option, value)``; False where it fails or is not Linux."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(option, value, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
