"""Write RESULTS.md, the course's measured results, from the files that hold them.

    python -m rlcourse.tools.results            # write RESULTS.md
    python -m rlcourse.tools.results --check    # exit 1 when RESULTS.md is not what it writes

No number in RESULTS.md is typed by hand: each is read from a file of the repository.

* the shipped run directories, ``notebooks/agents/*/config.json`` (algorithm, environment,
  command, training steps and seconds, the greedy evaluations and the step whose network was
  kept) and their ``weights.json`` (the 100-episode test that
  ``rlcourse.tools.half_precision`` made, in float32 and float16);
* the tuned settings' entries, ``rlcourse/hyperparameters/*.py`` (each one's command, the
  result the course measured with it and the notes of how the settings were found);
* the papers' tables as ``rlcourse reproduce ID --json`` stored them,
  ``notebooks/agents/comparison-tables/*.json``;
* lesson 09's sweeps, ``notebooks/agents/comparison-*/summary.json`` (every test episode of
  every run, from which the intervals are computed, seeded, as the lesson computes them).

The text around the tables is written here, and has no numbers of its own.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import math
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
RESULTS_FILE = ROOT / "RESULTS.md"
AGENTS = Path("notebooks") / "agents"
COMMAND = "python -m rlcourse.tools.results"

LESSONS: list[tuple[str, str, tuple[str, ...]]] = [
    ("02_reinforce", "REINFORCE", ("reinforce",)),
    ("03_dqn", "DQN", ("dqn",)),
    ("05_actor_critic", "actor-critic variants and A2C", ("actor-critic", "a2c")),
    ("06_a3c", "A3C", ("a3c",)),
    ("07_ddpg_td3", "DDPG and TD3", ("ddpg", "td3")),
    ("08_ppo", "PPO", ("ppo",)),
]
"""Each lesson's notebook, title and algorithms, in the course's order."""

UNITS = {"score": "pipes"}
"""What an ``info`` entry summarised by a test counts (Flappy Bird's score: pipes passed)."""

NAMES = {"reinforce": "REINFORCE", "dqn": "DQN", "a2c": "A2C", "actor-critic": "actor-critic",
         "ppo": "PPO", "a3c": "A3C", "ddpg": "DDPG", "td3": "TD3"}

INTRO = """\
Every number on this page is read from a file of the repository by
`python -m rlcourse.tools.results`, which wrote it; `python -m rlcourse.tools.results --check`
(run by the test suite) fails when the page is not what the files give. The files are the
shipped run directories in `notebooks/agents/` (each `config.json` records the command that
made the run, its settings, its greedy evaluations and the step whose network it kept;
`weights.json` the test of the kept network), the tuned settings in `rlcourse/hyperparameters/`
(each entry's command, the result measured with it and the notes of how the settings were
found), the papers' tables stored by `rlcourse reproduce ID --json` in
`notebooks/agents/comparison-tables/`, and the `summary.json` of each of lesson 09's sweeps
(every test episode of every run). To change a number, change the file it comes from (train,
test or reproduce again) and run `python -m rlcourse.tools.results`.

A test is greedy, over episodes seeded apart from any training, as `rlcourse evaluate DIR
--episodes N --seed S` plays them; "mean +- std" is over those episodes, and the interval in
brackets is the normal approximation's for the mean, `mean +- 1.96 std / sqrt(episodes)`.
Training seconds are
wall-clock on the development machine, often while another training shared its cores, so read
them as rough.
"""

AGENT_COLUMNS = ("environment", "run directory", "seed", "steps", "training (s)",
                 "network kept", "test: mean +- std [95% interval] (episodes, seed)",
                 "float16 weights")

AGENTS_TEXT = """\
Each lesson's section lists, per algorithm, its tuned settings for each environment (the
entries of `rlcourse/hyperparameters/ALGO.py`, which the algorithm's `DEFAULTS` are) and the
run directory that shows them at work; then each entry's command, the result measured with it
and the notes of how the settings were found. In the tables, "steps" is the run's budget, or
the steps it trained where it ended sooner (stopped by Ctrl-C, or, in a sweep, by reaching its
`stop_return`); "network kept" is the step whose greedy evaluation during training was the
best, with that evaluation's mean; a run without evaluations keeps its last network. The
float16 column is the same test with every weight rounded to half precision: a run is stored
in half precision only where no test episode changes.
"""

TABLE_1_TEXT = """\
The DQN/A3C/DDPG comparison report's Table 1, with every cell's agent
tested again (`rlcourse reproduce comparison-table-1 --json`, stored in
`notebooks/agents/comparison-tables/comparison-table-1.json`, which lesson 09 reads;
`--cells ALGO:TASK ...` tests only the named cells again and keeps the others as stored). DQN
and A3C play Flappy Bird from pixels as the report did (lesson 06's A3C on the game's
features is not a cell of the table); DDPG and TD3 play the continuous lander and the walkers'
own torques, DQN and A3C the report's discrete walkers. TD3 is not in the report: its row is
ours alone, and no TD3 cell counts as a beaten DDPG cell. A cell counts as beaten only for the
same algorithm on the same input as the report. A cell tested on
another machine than the one that trained its agent can differ a little from that agent's own
test above: the same network acts differently in a few borderline states on a CPU that rounds
differently. `rlcourse reproduce comparison-table-1 --train` retrains every agent of the table
with the command its `config.json` recorded, earlier stages of a curriculum first (`--dry-run`
prints the commands; `--backend ray` spreads them over a cluster), and the same flags work for
Table IV."""

TABLE_IV_TEXT = """\
The racetrack paper's Table IV (`rlcourse reproduce racetrack-table-iv --json`, stored in
`notebooks/agents/comparison-tables/racetrack-table-iv.json`): the shipped PPO, DDPG and A3C
agents, each trained with the paper's traffic, tested with each of the paper's traffic
settings on `rlcourse/LapRacetrack-v0`.
"""

SWEEPS_TEXT = """\
Lesson 09 trains every algorithm with its tuned settings on the same seeds
(`rlcourse reproduce learning-curves`, the command of each sweep below) and tests the network
each run kept. The intervals are percentile bootstrap intervals: "episodes resampled" redraws
each run's test episodes from its own (episodes resampled within runs), "runs resampled"
redraws whole runs, the
wider and more honest of the two with this few seeds. "Steps to threshold" is the first
greedy evaluation during training that reached the environment's threshold (for an algorithm
that makes none, the first time the mean of the sweep's window of training episodes did); a
run that never got there counts as infinitely slow, so the median exists only where more than
half the runs got there.
"""

ELSEWHERE_TEXT = """\
These measurements are printed by a command rather than stored, so this page names the
command and not its numbers; each lesson shows what it measured. `make benchmark` runs every
benchmark script.
"""

ELSEWHERE: list[tuple[str, str]] = [
    ("Sutton & Barto Figures 13.1 and 13.2 (the short corridor, lesson 02)",
     "`rlcourse reproduce sutton-barto-13.1 --json`, "
     "`rlcourse reproduce sutton-barto-13.2 --json`"),
    ("Sutton & Barto Figure 7.2 (n-step TD on the random walk, lesson 04)",
     "`rlcourse reproduce sutton-barto-7.2 --json`"),
    ("the policy gradient theorem checked, and the four scores' bias and variance (lesson 05)",
     "`notebooks/05_actor_critic.ipynb`, its first sections"),
    ("REINFORCE: the batched trainer against the lecture's per-step version",
     "`python benchmarks/reinforce_cartpole.py`"),
    ("DQN, A2C, PPO and TD3 against Stable-Baselines3 with RL Zoo's settings",
     "`pip install -e \".[benchmark]\"`, then `python benchmarks/dqn_vs_sb3.py`, "
     "`a2c_vs_sb3.py --seeds 0 1 2 3 4`, `ppo_vs_sb3.py`, `td3_vs_sb3.py`"),
    ("DDPG's and TD3's updates and training steps per second",
     "`OMP_NUM_THREADS=1 python benchmarks/ddpg_speed.py --steps 2000 --repeats 3`"),
    ("replay memories: bytes per transition, adding and sampling",
     "`python benchmarks/replay_memory.py`"),
    ("the racetrack's occupancy grid against highway-env's",
     "`python benchmarks/racetrack_speed.py --steps 100 --repeats 5`"),
    ("the grading sandbox's cost",
     "`python benchmarks/grading_sandbox.py --notebooks 3 --repeats 3`"),
]
"""What a command prints and no file stores, and the command."""


# --- reading the files ----------------------------------------------------------------------


def _json(path: Path) -> Any:
    return json.loads(path.read_text())


def run_directories(root: Path) -> dict[str, dict[str, Any]]:
    """``notebooks/agents/NAME`` to its ``config.json`` (and ``weights.json`` as
    ``"weights"`` where there is one), for every shipped run directory outside the sweeps."""
    runs = {}
    for path in sorted((root / AGENTS).glob("*/config.json")):
        record = _json(path)
        weights = path.parent / "weights.json"
        record["weights"] = _json(weights) if weights.is_file() else None
        record["network_shipped"] = (path.parent / "model.pt").is_file()
        runs[(AGENTS / path.parent.name).as_posix()] = record
    return runs


def _run_record(root: Path, agent: str) -> dict[str, Any]:
    """A run directory's ``config.json``, with its ``weights.json`` as ``"weights"`` and, for
    a run of a sweep, its test in the sweep's ``summary.json`` as ``"sweep_test"``."""
    import numpy as np

    record = _json(root / agent / "config.json")
    weights = root / agent / "weights.json"
    record["weights"] = _json(weights) if weights.is_file() else None
    record["network_shipped"] = (root / agent / "model.pt").is_file()
    record["sweep_test"] = None
    summary_path = (root / agent).parent / "summary.json"
    if summary_path.is_file():
        summary = _json(summary_path)
        for entry in summary["algos"].values():
            for run in entry["runs"]:
                if run["dir"] == Path(agent).name:
                    returns = np.array(run["test_returns"], dtype=float)
                    record["sweep_test"] = {"mean": float(returns.mean()),
                                            "std": float(returns.std()),
                                            "episodes": len(returns),
                                            "seed": summary["test_seed"],
                                            "train_steps": run["train_steps"]}
    return record


# --- formatting -------------------------------------------------------------------------------


def resume_lines(record: dict[str, Any]) -> list[str]:
    """The ``rlcourse train --resume`` of each time a run continued (its ``config.json``'s
    ``resumes``), as comments naming the step and the time: a run trained across sittings."""
    return [f"rlcourse train --resume DIR  # at step {resume['at_step']:,}, {resume['utc']}"
            for resume in record.get("resumes", [])]


def _number(value: float, digits: int = 2) -> str:
    return f"{value:,.{digits}f}"


def _steps(value: float) -> str:
    return f"{value:,.0f}"


def _row(cells: Iterable[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _table(columns: Iterable[str], rows: Iterable[Iterable[str]],
           right: Iterable[int] = ()) -> list[str]:
    columns = list(columns)
    align = ["---:" if i in set(right) else "---" for i in range(len(columns))]
    return [_row(columns), _row(align), *(_row(row) for row in rows)]


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def steps_trained(record: dict[str, Any]) -> str:
    """The steps a run trained: its budget, where Ctrl-C stopped it, or, for a sweep's run,
    the steps its sweep counted (``stop_return`` can end a run before its budget)."""
    budget = record["config"]["total_steps"]
    stopped = record.get("stopped_early_at_step")
    if stopped is not None:
        return f"{_steps(stopped)} (stopped; budget {_steps(budget)})"
    sweep = record.get("sweep_test")
    if sweep is not None and sweep["train_steps"] != budget:
        return f"{_steps(sweep['train_steps'])} (budget {_steps(budget)})"
    return _steps(budget)


def network_kept(record: dict[str, Any]) -> str:
    """The step whose network the run kept, with that greedy evaluation's mean."""
    evaluations = record.get("evaluations") or []
    selected = record.get("selected_step")
    if not evaluations or selected is None:
        return "the last"
    chosen = [e for e in evaluations if e["steps"] == selected]
    episodes = record["config"].get("eval_episodes")
    if not chosen:
        return f"step {_steps(selected)}"
    return (f"step {_steps(selected)}: {_number(chosen[0]['mean'], 1)} over {episodes} "
            f"episodes, the best of {len(evaluations)} evaluations")


def _interval(mean: float, std: float, episodes: int) -> str:
    """``[low, high]``: the 95% interval of a mean over ``episodes`` test episodes."""
    half_width = 1.96 * std / math.sqrt(episodes)
    return f"[{_number(mean - half_width)}, {_number(mean + half_width)}]"


def test_score(record: dict[str, Any], table_1_cell: str | None = None) -> str:
    """The stored test of the kept network (``weights.json``), else its Table 1 cell."""
    weights = record.get("weights")
    sweep = record.get("sweep_test")
    if sweep is not None:
        return (f"{_number(sweep['mean'])} +- {_number(sweep['std'])} "
                f"{_interval(sweep['mean'], sweep['std'], sweep['episodes'])} "
                f"({sweep['episodes']}, seed {sweep['seed']}; the sweep's test)")
    if weights is None:
        return f"{table_1_cell} (Table 1)" if table_1_cell else "not stored"
    float32 = weights["float32"]
    where = f"({weights['episodes']}, seed {weights['seed']})"
    interval = _interval(float32["mean"], float32["std"], weights["episodes"])
    text = f"{_number(float32['mean'])} +- {_number(float32['std'])} {interval} {where}"
    key = weights.get("info_key")
    if key:
        text = (f"{_number(float32[f'{key}_mean'])} {UNITS.get(key, key)} on average; return "
                f"{_number(float32['mean'])} +- {_number(float32['std'])} {interval} {where}")
    return text


def half_precision(record: dict[str, Any]) -> str:
    weights = record.get("weights")
    if weights is None:
        return "not tested"
    key = weights.get("info_key")
    float16 = weights["float16"]
    value = float16[f"{key}_mean"] if key else float16["mean"]
    verdict = "same episodes, stored float16" if weights["identical"] else "changes, kept float32"
    if not record.get("network_shipped", True):  # a curriculum's stage shipped without it
        verdict = ("same episodes" if weights["identical"] else "changes") + "; network not shipped"
    return f"{_number(value)}: {verdict}"


def _table_1_cells(root: Path) -> dict[str, str]:
    """Run directory to its Table 1 cell, ``mean +- std (max)``."""
    from rlcourse.reproduce import agent_dir
    from rlcourse.reproduce.comparison import ENVIRONMENTS, SCORE_INFO_KEYS, cell_interval

    path = root / AGENTS / "comparison-tables" / "comparison-table-1.json"
    if not path.is_file():
        return {}
    table = _json(path)
    cells = {}
    for algo, row in ENVIRONMENTS.items():
        for task, env_id in row.items():
            cell = (table.get(algo) or {}).get(task)
            if cell is None:
                continue
            key = SCORE_INFO_KEYS.get(task)
            unit = f" {UNITS.get(key, key)}" if key else ""
            run = agent_dir(algo, env_id, AGENTS).as_posix()
            low, high = cell_interval(cell)["ci95"]
            cells[run] = (f"{_number(cell['mean'])} +- {_number(cell['std'])}{unit} "
                          f"[{_number(low)}, {_number(high)}] (max {_number(cell['max'])}, "
                          f"{cell['episodes']} episodes)")
    return cells


# --- the sections -----------------------------------------------------------------------------


def lesson_section(root: Path, notebook: str, title: str, algos: tuple[str, ...],
                   runs: dict[str, dict[str, Any]], table_1: dict[str, str]) -> list[str]:
    """One lesson: per algorithm, a table of its tuned environments and their run
    directories, then each entry's command, result and notes."""
    from rlcourse.hyperparameters import MODULES, tuned

    number = notebook.split("_")[0]
    lines = [f"## Lesson {number}: {title}", "",
             f"[`notebooks/{notebook}.ipynb`](notebooks/{notebook}.ipynb)", ""]
    for algo in algos:
        entries = tuned(algo)
        extra = [(name, record) for name, record in runs.items()
                 if record["algo"] == algo and name not in {e.agent for e in entries.values()}]
        module = importlib.import_module(f"rlcourse.hyperparameters.{MODULES[algo]}")
        lines += [f"### {NAMES[algo]}", "", inspect.cleandoc(module.__doc__ or "").strip(), ""]
        records = {env_id: _run_record(root, entry.agent)
                   for env_id, entry in entries.items() if entry.agent is not None}
        rows = []
        for env_id, entry in entries.items():
            if entry.agent is None:
                rows.append([f"`{env_id}`", "none shipped", *[""] * 6])
                continue
            rows.append(_agent_row(env_id, entry.agent, records[env_id], table_1))
        for name, record in extra:
            rows.append(_agent_row(record["env_id"], name, record, table_1))
        lines += _table(AGENT_COLUMNS, rows, right=(2, 3, 4)) + [""]
        for env_id, entry in entries.items():
            lines += [f"#### {NAMES[algo]} on `{env_id}`", ""]
            if entry.agent is not None:
                lines += [f"`{entry.agent}` was made by", "", "```", entry.command,
                          *resume_lines(records[env_id]), "```", ""]
            else:
                lines += ["No run is shipped; the settings are used by", "", "```",
                          entry.command, "```", ""]
            lines += [f"Result: {entry.result}.", ""]
            if entry.notes:
                lines += [entry.notes, ""]
        for name, record in extra:
            lines += [f"#### {NAMES[algo]} on `{record['env_id']}`: `{name}`", "",
                      f"`{name}` (a later stage of the entry above, named in its notes) was "
                      "made by", "", "```", record["command"], "```", ""]
    return lines


def _agent_row(env_id: str, name: str, record: dict[str, Any],
               table_1: dict[str, str]) -> list[str]:
    return [f"`{env_id}`", f"`{name}`", str(record["seed"]), steps_trained(record),
            _number(record["train_wall_s"], 0), network_kept(record),
            test_score(record, table_1.get(name)), half_precision(record)]


def stored_table_section(root: Path, reproduction_id: str, heading: str,
                         text: str) -> list[str]:
    """A paper's table as ``rlcourse reproduce ID --json`` stored it, formatted as the
    reproduction formats it."""
    from rlcourse.reproduce import get_reproduction

    path = root / AGENTS / "comparison-tables" / f"{reproduction_id}.json"
    lines = [f"## {heading}", "", text.rstrip(), ""]
    if not path.is_file():
        return lines + ["Not stored yet.", ""]
    table = get_reproduction(reproduction_id).format(_json(path))
    assert table is not None  # the reproductions that store a comparison table format it
    return lines + [table.rstrip(), ""]


def sweeps_section(root: Path) -> list[str]:
    """Lesson 09: per sweep, every algorithm's test scores with their intervals."""
    import numpy as np

    from rlcourse.reproduce.learning_curves import summary_table

    lines = ["## Lesson 09: every algorithm with the same seeds", "",
             "[`notebooks/09_comparison.ipynb`](notebooks/09_comparison.ipynb)", "",
             SWEEPS_TEXT.rstrip(), ""]
    for path in sorted((root / AGENTS).glob("comparison-*/summary.json")):
        summary = _json(path)
        folder = (AGENTS / path.parent.name).as_posix()
        threshold = _number(summary["threshold"], 0)
        lines += [f"### `{summary['env_id']}`", "",
                  f"Seeds {', '.join(map(str, summary['seeds']))}; each kept network tested on "
                  f"{summary['test_episodes']} episodes seeded from {summary['test_seed']}; "
                  f"threshold {threshold}; run directories and `summary.json` in `{folder}`, "
                  "made by", "", "```", summary["command"], "```", ""]
        columns = ("algorithm", "mean [95% CI, episodes resampled]", "[95% CI, runs resampled]",
                   "IQM [95% CI]", "test mean by seed", f"median steps to {threshold}",
                   f"median s to {threshold}", "training run (s): median [range]",
                   "network kept by seed (step)")
        rows = []
        by_label = summary["algos"]
        for row in sorted(summary_table(summary), key=lambda r: r["algo"]):
            runs = by_label[row["algo"]]["runs"]
            reached = f" ({row['steps_reached']} of {len(runs)})" \
                if row["steps_reached"] < len(runs) else ""
            steps = row["steps_to_threshold"]
            seconds = row["seconds_to_threshold"]
            seeds = " / ".join(_number(float(np.mean(run["test_returns"])), 1) for run in runs)
            seconds_each = [run["train_wall_s"] for run in runs]
            rows.append([
                f"{NAMES.get(row['algo'], row['algo'])}",
                f"{_number(row['mean'], 1)} [{_number(row['mean_ci'][0], 1)}, "
                f"{_number(row['mean_ci'][1], 1)}]",
                f"[{_number(row['mean_ci_runs'][0], 1)}, {_number(row['mean_ci_runs'][1], 1)}]",
                f"{_number(row['iqm'], 1)} [{_number(row['iqm_ci'][0], 1)}, "
                f"{_number(row['iqm_ci'][1], 1)}]",
                seeds,
                ("not reached" if steps is None else _steps(steps)) + reached,
                "" if seconds is None else _number(seconds, 1),
                f"{_number(row['train_s'], 0)} [{_number(min(seconds_each), 0)}, "
                f"{_number(max(seconds_each), 0)}]",
                " / ".join("last" if run["selected_step"] is None else _steps(run["selected_step"])
                           for run in runs)])
        sets = {label: entry["set"] for label, entry in by_label.items() if entry["set"]}
        lines += _table(columns, rows, right=(1, 2, 3, 4, 5, 6, 7, 8)) + [""]
        if sets:
            lines += ["Overrides: " + "; ".join(f"{label} `{' '.join(values)}`"
                                                for label, values in sets.items()), ""]
    return lines


def half_precision_section(root: Path, runs: dict[str, dict[str, Any]]) -> list[str]:
    """Every shipped run's test in float32 and float16 (``weights.json``), and that of every
    sweep run that was tested so."""
    runs = dict(runs)
    for path in sorted((root / AGENTS).glob("comparison-*/*/weights.json")):
        name = (AGENTS / path.parent.parent.name / path.parent.name).as_posix()
        runs[name] = {"weights": _json(path)}
    lines = ["## Half-precision weights", "",
             "`python -m rlcourse.tools.half_precision notebooks/agents/RUN` plays each agent's "
             "test as trained and with every weight rounded to float16, and rewrites `model.pt` "
             "in half precision only where every episode comes out the same; `weights.json` "
             "records both.", ""]
    rows = []
    for name, record in runs.items():
        weights = record["weights"]
        if weights is None:
            rows.append([f"`{name}`", "not tested", "", "", ""])
            continue
        key = weights.get("info_key")
        stat = f"{key}_mean" if key else "mean"
        sizes = weights["bytes"]
        rows.append([f"`{name}`" + (f" ({key})" if key else ""),
                     _number(weights["float32"][stat]), _number(weights["float16"][stat]),
                     "yes" if weights["identical"] else "no",
                     f"{sizes['float32']:,} -> {sizes['float16']:,}, "
                     + (f"stored {weights['dtype']}" if record.get("network_shipped", True)
                        else "network not shipped")])
    lines += _table(("run directory", "float32 test", "float16 test", "same episodes",
                     "bytes"), rows, right=(1, 2)) + [""]
    return lines


def render(root: Path = ROOT) -> str:
    """RESULTS.md as the files under ``root`` give it."""
    runs = run_directories(root)
    table_1 = _table_1_cells(root)
    lines = ["# Measured results", "",
             f"<!-- Written by `{COMMAND}`: edit the files it reads, not this page. -->", "",
             INTRO.rstrip(), "", AGENTS_TEXT.rstrip(), "", "## Contents", ""]
    sections = [(f"Lesson {nb.split('_')[0]}: {title}", None) for nb, title, _ in LESSONS] + [
        ("The racetrack paper's Table IV", None),
        ("Lesson 09: every algorithm with the same seeds", None),
        ("The DQN/A3C/DDPG comparison report's Table 1", None),
        ("Half-precision weights", None), ("Measured by a command, not stored", None)]
    for heading, _ in sections:
        anchor = "".join(c for c in heading.lower().replace(" ", "-")
                         if c.isalnum() or c in "-_")
        lines.append(f"- [{heading}](#{anchor})")
    lines.append("")
    for notebook, title, algos in LESSONS:
        lines += lesson_section(root, notebook, title, algos, runs, table_1)
    lines += stored_table_section(root, "racetrack-table-iv", "The racetrack paper's Table IV",
                                  TABLE_IV_TEXT)
    lines += sweeps_section(root)
    lines += stored_table_section(root, "comparison-table-1",
                                  "The DQN/A3C/DDPG comparison report's Table 1", TABLE_1_TEXT)
    lines += half_precision_section(root, runs)
    lines += ["## Measured by a command, not stored", "", ELSEWHERE_TEXT.rstrip(), ""]
    lines += _table(("what", "command"), ELSEWHERE) + [""]
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 when RESULTS.md differs from what would "
                        "be written")
    parser.add_argument("--out", type=Path, default=RESULTS_FILE, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        if not args.out.is_file() or args.out.read_text() != text:
            print(f"{args.out.name} is out of date with the files it is written from: run "
                  f"`{COMMAND}`", file=sys.stderr)
            return 1
        return 0
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
