"""What runs inside the sandbox: the child process that executes one notebook (``child_main``).

``rlcourse.grading.sandbox.run_in_sandbox`` starts it as ``python -I -c "import sys;
sys.path.insert(0, sys.argv[1]); from rlcourse.grading.sandbox_child import child_main; ..."``,
inside bwrap, where only the system, the interpreter, the virtual environment, the ``rlcourse``
package and the job's own copy are visible. The child applies resource limits (address space,
file size, processes, CPU time), imports what it needs while still privileged, replaces the
lesson's reference implementations with stubs, drops privileges, runs the notebook's code cells
in an IPython shell (check cells and cells tagged ``grading-skip`` are skipped), tells the
parent it is ready, and only then reads the cases from its standard input. It answers with one
JSON line per case on a dedicated pipe (the protocol: ``rlcourse.grading.sandbox_common``).

The submission's code runs in this process, so it holds only what it needs: this module imports
nothing of the grader's side (``sandbox``, ``sandbox_bwrap``, ``sandbox_reaper``), only the
standard library and ``sandbox_common``, and ``child_main`` then the lesson's exercises, numpy,
torch and IPython. ``tests/test_sandbox.py`` checks it.
"""

from __future__ import annotations

import ast
import contextlib
import json
import os
import signal
import sys
from typing import Any, cast

from rlcourse.grading.sandbox_common import MAX_MESSAGE, enterable_by_others, parse_cell, prctl

_PR_SET_PDEATHSIG, _PR_SET_DUMPABLE, _PR_SET_NO_NEW_PRIVS = 1, 4, 38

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

    # The updates graded with reference building blocks come last (see below).
    exercises = sorted(exercises_for_lesson(config["lesson"]),
                       key=lambda exercise: bool(exercise.graded_with))
    sources = _cells_to_run(config["notebook"])
    _preload_stdlib(sources)
    shell_class = _shell_class()
    stubbed = _stub_references(exercises)
    reach_stdlib = _keep_stdlib_reachable() if config["uid"] is not None else None
    _drop_privileges(config["uid"])
    # Set after the drop: before it, a root harness without CAP_SYS_RESOURCE (inside bwrap)
    # would count root's processes; lowering the limit needs no privilege.
    with contextlib.suppress(ValueError, OSError):
        resource.setrlimit(resource.RLIMIT_NPROC, (config["nproc"], config["nproc"]))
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
        with _reference_building_blocks(shell.user_ns, exercise, stubbed):
            for index, inputs in enumerate(cases.get(exercise.name, [])):
                send(_run_one_case(exercise, fn, inputs, index, WrongOutput))
    send({"type": "done"})
    os._exit(0)  # skip atexit handlers and threads the notebook may have registered


@contextlib.contextmanager
def _reference_building_blocks(namespace: dict[str, Any], exercise: Any,
                               stubbed: dict[str, _Stubbed]) -> Any:
    """While ``exercise`` is graded, bind the reference implementation of each building block
    it is ``graded_with`` to that name in the notebook's namespace, working (the student's own
    are put back afterwards, and the references stubbed out again): one mistake, one charge.
    These exercises are graded after every other, so no building block is graded while its
    reference works."""
    saved = {name: namespace[name] for name in exercise.graded_with if name in namespace}
    with contextlib.ExitStack() as stack:
        for name in exercise.graded_with:
            if name in stubbed:
                namespace[name] = stack.enter_context(stubbed[name].working())
        try:
            yield
        finally:
            for name in exercise.graded_with:
                if name in saved:
                    namespace[name] = saved[name]
                else:
                    namespace.pop(name, None)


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
    line.update(error=kind, message=message[:MAX_MESSAGE])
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
    chunks: list[bytes] = []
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
        metadata = (cast("dict[str, Any]", cell.get("metadata"))
                    if isinstance(cell.get("metadata"), dict) else {})
        nbgrader = (cast("dict[str, Any]", metadata.get("nbgrader"))
                    if isinstance(metadata.get("nbgrader"), dict) else {})
        tags = (cast("list[Any]", metadata.get("tags"))
                if isinstance(metadata.get("tags"), list) else [])
        if nbgrader.get("grade") is True or "grading-skip" in tags:
            continue
        source = cell.get("source", "")
        sources.append("".join(source) if isinstance(source, list) else str(source))
    return sources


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
              if os.path.isdir(prefix) and not enterable_by_others(prefix)]
    if not opened or not os.path.isdir("/proc/self/fd"):
        return None

    def move(path: str) -> str:
        for prefix, fd in opened:
            if path == prefix or path.startswith(prefix + os.sep):
                return f"/proc/self/fd/{fd}{path[len(prefix):]}"
        return path

    def apply() -> None:
        # A credential change makes /proc/self root-owned; dumpable gives it back to us.
        prctl(_PR_SET_DUMPABLE, 1)
        sys.path[:] = [move(p) for p in sys.path]
        for module in list(sys.modules.values()):
            paths = getattr(module, "__path__", None)
            if isinstance(paths, list):
                paths[:] = [move(p) for p in paths]
        sys.path_importer_cache.clear()

    return apply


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


class _Stubbed:
    """A reference implementation made unusable, and how to give it back for a while."""

    def __init__(self, reference: Any, stub: Any, aliases: list[tuple[Any, str]]) -> None:
        self.reference, self.stub, self.aliases = reference, stub, aliases
        self.original = None
        with contextlib.suppress(AttributeError):
            self.original = (reference.__code__, reference.__defaults__,
                             reference.__kwdefaults__)

    def _set(self, code: Any, defaults: Any, kwdefaults: Any, alias: Any) -> None:
        with contextlib.suppress(AttributeError, TypeError, ValueError):
            self.reference.__code__ = code
            self.reference.__defaults__ = defaults
            self.reference.__kwdefaults__ = kwdefaults
        for module, attribute in self.aliases:
            setattr(module, attribute, alias)

    def stub_out(self) -> None:
        """Every alias of the reference raises."""
        self._set(self.stub.__code__, self.stub.__defaults__, self.stub.__kwdefaults__,
                  self.stub)

    @contextlib.contextmanager
    def working(self) -> Any:
        """The reference works again inside the block (its original function is yielded)."""
        if self.original is None:
            yield self.stub
            return
        self._set(*self.original, self.reference)
        try:
            yield self.reference
        finally:
            self.stub_out()


def _stub_references(exercises: list[Any]) -> dict[str, _Stubbed]:
    """Make the lesson's reference implementations unusable for the notebook.

    The function objects' code is replaced, so every alias (module attributes, re-exports,
    default arguments, the exercise specs) raises; module attributes are replaced as well.
    The child needs the references only as the building blocks a whole update is graded with
    (``Exercise.graded_with``), which ``_reference_building_blocks`` gives back for the while.
    """
    stubbed = {}
    for exercise in exercises:
        reference = exercise.reference
        name = exercise.name

        def stub(*args: Any, __name: str = name, **kwargs: Any) -> Any:
            raise RuntimeError(f"the reference {__name} is not available while grading: "
                               "write your own")

        aliases = []
        for module in list(sys.modules.values()):
            if not getattr(module, "__name__", "").startswith("rlcourse"):
                continue
            for attribute, value in list(vars(module).items()):
                if value is reference:
                    aliases.append((module, attribute))
        stubbed[name] = _Stubbed(reference, stub, aliases)
    # Only once every original is recorded: two exercises may share one reference function.
    for exercise in exercises:
        stubbed[exercise.name].stub_out()
        object.__setattr__(exercise, "reference", stubbed[exercise.name].stub)
    return stubbed


def _drop_privileges(uid: int | None) -> None:
    """Switch to the sandbox uid (all of real, effective and saved ids; no groups)."""
    if uid is not None:
        os.setgroups([])
        os.setresgid(uid, uid, uid)
        os.setresuid(uid, uid, uid)
        if os.getuid() != uid or os.geteuid() != uid:
            os._exit(70)
    prctl(_PR_SET_NO_NEW_PRIVS, 1)  # setuid programs cannot give privileges back
    # Die with the grader; set after the drop because a credential change clears it.
    prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
