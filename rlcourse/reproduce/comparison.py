"""Table 1 of "Comparing Deep Q-Learning, Asynchronous Advantage Actor Critic, and Deep
Deterministic Policy Gradient" (the DQN/A3C/DDPG comparison report): max, mean and standard
deviation over 100 test episodes of DQN, A3C and DDPG on Flappy Bird, LunarLander,
BipedalWalker and BipedalWalkerHardcore.

Each of our cells comes from a shipped run directory, ``notebooks/agents/ALGO-ENV`` (``ENV`` is
the environment id without its ``rlcourse/`` prefix, e.g. ``dqn-LunarLander-v3``), tested
greedily on the environment ``ENVIRONMENTS[algo][task]`` names: 100 episodes, seeded ``TEST_SEED
+ i`` (5 in quick mode). ``--cells`` tests only some cells again and takes the others from the
stored table (``table_1``'s ``cells``). On Flappy Bird the report counts pipes, not rewards, so
that cell summarises the game's own score (``info["score"]`` at the end of each episode) rather
than the return. TD3 (lesson 07) is an extra row on the tasks DDPG ran; the report has no TD3,
so TD3's cells are never counted against the report's DDPG.

**What counts as beaten.** A report cell (11 of them: DQN and A3C on four tasks, DDPG on three)
counts as beaten only by the same algorithm on the same input as the report
(``REPORT_ENVIRONMENTS``): a cell that records another environment (an A3C cell from Flappy
Bird's 12 features, where the report's A3C played from pixels, as the table once held) is
another row, reported beside it but not counted. A cell is beaten when our mean over its test
episodes is above the report's mean; ``cell_verdicts`` gives each cell's 95% interval (the
normal approximation ``mean +- 1.96 s / sqrt(n)``, with ``s`` the episodes' sample standard
deviation) and says where the margin is less than one standard error ``s / sqrt(n)``, that is,
where another 100 test episodes could well reverse it.

An agent that is not trained yet is not an error: its cell is ``None`` (JSON ``null``) in our
rows and the formatted table says so. A task an algorithm cannot run (DDPG and TD3 on Flappy
Bird, whose actions are discrete) has no key at all, as in the report.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rlcourse.reproduce import AGENTS_DIR, agent_dir
from rlcourse.seed_ranges import TEST_SEED

TASKS: dict[str, str] = {
    "flappy-bird": "Flappy Bird",
    "lunar-lander": "LunarLander",
    "bipedal-walker": "BipedalWalker",
    "bipedal-walker-hardcore": "BipedalWalkerHardcore",
}
"""The report's columns: our key and its name in the table."""

ENVIRONMENTS: dict[str, dict[str, str]] = {
    # DQN learns Flappy Bird from pixels, as in the report (lesson 03); the walkers with the
    # report's 81 discrete actions and 4 stacked observations (rlcourse.envs.bipedal_discrete).
    "dqn": {"flappy-bird": "rlcourse/FlappyBirdPixels-v0",
            "lunar-lander": "LunarLander-v3",
            "bipedal-walker": "rlcourse/BipedalWalkerDiscrete-v0",
            "bipedal-walker-hardcore": "rlcourse/BipedalWalkerHardcoreDiscrete-v0"},
    # A3C too: the report's input and its conv network (lesson 06 also ships an A3C agent on
    # the game's 12 features, which is not a cell of this table).
    "a3c": {"flappy-bird": "rlcourse/FlappyBirdPixels-v0",
            "lunar-lander": "LunarLander-v3",
            "bipedal-walker": "rlcourse/BipedalWalkerDiscrete-v0",
            "bipedal-walker-hardcore": "rlcourse/BipedalWalkerHardcoreDiscrete-v0"},
    # DDPG needs continuous actions: LunarLanderContinuous and the walkers' own torques.
    "ddpg": {"lunar-lander": "LunarLanderContinuous-v3",
             "bipedal-walker": "BipedalWalker-v3",
             "bipedal-walker-hardcore": "BipedalWalkerHardcore-v3"},
    # Not in the report: TD3 on DDPG's tasks.
    "td3": {"lunar-lander": "LunarLanderContinuous-v3",
            "bipedal-walker": "BipedalWalker-v3",
            "bipedal-walker-hardcore": "BipedalWalkerHardcore-v3"},
}
"""The environment id each algorithm is tested on, per task; the rows of our table."""

EXTRA_ALGOS = ("td3",)
"""Rows of ``ENVIRONMENTS`` that the report does not have."""

REPORT_ENVIRONMENTS: dict[str, dict[str, str]] = {
    "dqn": dict(ENVIRONMENTS["dqn"]),
    # The report's A3C played Flappy Bird from the same 4 stacked 84 x 84 frames as its DQN.
    "a3c": {**ENVIRONMENTS["a3c"], "flappy-bird": "rlcourse/FlappyBirdPixels-v0"},
    "ddpg": dict(ENVIRONMENTS["ddpg"]),
}
"""The input of each of the report's cells, as the environment id that gives it: a cell of ours
counts against the report only where it was tested on this environment."""

INPUT_NAMES: dict[str, str] = {
    "rlcourse/FlappyBirdPixels-v0": "pixels (4 stacked 84 x 84 frames)",
    "rlcourse/FlappyBirdVector-v0": "the game's 12 features",
}
"""How the formatted table names an input where ours and the report's differ."""

Z_95 = 1.959963984540054
"""The standard normal's 97.5% quantile: a 95% interval is the mean +- Z_95 standard errors."""

SCORE_INFO_KEYS: dict[str, str] = {"flappy-bird": "score"}
"""Tasks whose cell summarises an entry of the final ``info`` (the pipes passed) instead of the
return."""

PAPER_TABLE_1: dict[str, dict[str, dict[str, float]]] = {
    "dqn": {"flappy-bird": {"mean": 109.54, "max": 264.00, "std": 82.58},
            "lunar-lander": {"mean": 51.57, "max": 81.61, "std": 13.29},
            "bipedal-walker": {"mean": 184.08, "max": 287.71, "std": 92.31},
            "bipedal-walker-hardcore": {"mean": 72.13, "max": 281.09, "std": 104.74}},
    "a3c": {"flappy-bird": {"mean": 109.78, "max": 264.00, "std": 87.46},
            "lunar-lander": {"mean": -18.23, "max": 47.63, "std": 28.70},
            "bipedal-walker": {"mean": 185.33, "max": 318.45, "std": 130.53},
            "bipedal-walker-hardcore": {"mean": 24.47, "max": 114.84, "std": 32.48}},
    "ddpg": {"lunar-lander": {"mean": -71.41, "max": -7.76, "std": 19.03},
             "bipedal-walker": {"mean": -19.34, "max": 3.83, "std": 40.83},
             "bipedal-walker-hardcore": {"mean": -25.61, "max": 6.57, "std": 31.30}},
}
"""The report's Table 1, over its 100 test episodes (DDPG has no Flappy Bird cell). Its text
gives DQN's BipedalWalkerHardcore mean as 71.1; the table's 72.13 is the figure used here."""

PAPER_EPISODES = 100


def shipped_run(algo: str, task: str) -> Path:
    """The run directory of the shipped agent of ``algo`` on ``task``."""
    return agent_dir(algo, ENVIRONMENTS[algo][task], AGENTS_DIR)  # tests swap AGENTS_DIR


def agent_dirs() -> list[Path]:
    """Every run directory the table reads, shipped or not, each after the run directories its
    training started from (a curriculum's earlier stages, e.g. the pixel DQN's first stage),
    which are not cells of the table: ``--train`` retrains these, earlier stages first."""
    from rlcourse.reproduce.retrain import with_earlier_stages

    return with_earlier_stages(shipped_run(algo, task)
                               for algo, row in ENVIRONMENTS.items() for task in row)


def load_agent(algo: str, task: str) -> Any:
    """The greedy ``act_fn`` of the shipped agent of ``algo`` on ``task``, or None when it is
    not trained yet; a ValueError when the run directory holds another algorithm's agent or
    one trained on another environment."""
    from rlcourse.algos.registry import act_fn_from_checkpoint
    from rlcourse.checkpoints import load_checkpoint
    from rlcourse.runs import read_config

    run_dir = shipped_run(algo, task)
    if not (run_dir / "model.pt").exists():
        return None
    env_id = ENVIRONMENTS[algo][task]
    checkpoint = load_checkpoint(run_dir / "model.pt")
    trained_env = checkpoint.get("config", {}).get("env_id") or read_config(run_dir)["env_id"]
    if checkpoint.get("algo") != algo or trained_env != env_id:
        raise ValueError(
            f"{run_dir} should hold an agent trained by {algo} on {env_id} (the table's "
            f"{algo.upper()} on {TASKS[task]}), but its checkpoint was written by "
            f"{checkpoint.get('algo')!r} on {trained_env!r}; retrain it with "
            f"`rlcourse train {algo} --env {env_id} --out {run_dir}` or remove it")
    return act_fn_from_checkpoint(checkpoint, env_id)


def parse_cells(cells: Sequence[str]) -> list[tuple[str, str]]:
    """``["a3c:flappy-bird", ...]`` as ``[("a3c", "flappy-bird"), ...]``; a ValueError naming
    the bad entry and the cells there are (``ALGO:TASK`` for every algorithm and task of
    ``ENVIRONMENTS``)."""
    every = [f"{algo}:{task}" for algo, row in ENVIRONMENTS.items() for task in row]
    parsed = []
    for entry in cells:
        algo, _, task = entry.partition(":")
        if task not in ENVIRONMENTS.get(algo, {}):
            raise ValueError(f"no cell {entry!r} in Table 1; cells are ALGO:TASK, one of: "
                             f"{', '.join(every)}")
        parsed.append((algo, task))
    return parsed


def table_1(quick: bool = False, out_dir: Path | None = None,
            episodes: int | None = None, cells: Sequence[str] | None = None,
            stored: dict[str, Any] | None = None) -> dict[str, Any]:
    """Test every shipped agent of the table and put its cell beside the report's.

    With ``cells`` (``["a3c:flappy-bird", ...]``, see ``parse_cells``) only those cells are
    tested again; every other cell is taken as it is from ``stored`` (default: the table
    stored in ``notebooks/agents/comparison-tables/comparison-table-1.json``), which gives
    the same numbers as testing it again, since a test is seeded and the agents did not
    change: a shipped agent that changed must be named. A stored cell that records another
    environment than ``ENVIRONMENTS`` names now is refused (a ValueError: name it in
    ``cells``); one stored before cells recorded their environment is taken as tested on
    the one ``ENVIRONMENTS`` names.

    Returns:
        ``{algo: {task: {"mean", "max", "std", "episodes", "env_id", "se", "ci95"} or None,
        ...}, ..., "paper":
        {algo: {task: {"mean", "max", "std", "episodes": 100}}}}`` for every algorithm of
        ``ENVIRONMENTS`` (dqn, a3c, ddpg and the extra td3) and each of its tasks; ``None``
        where that agent is not trained yet. With ``out_dir``, also writes ``table_1.md``
        there.
    """
    import numpy as np

    import rlcourse.envs  # noqa: F401  (registers Flappy Bird and the discrete walkers)
    from rlcourse.evaluation import evaluate

    episodes = episodes or (5 if quick else 100)
    retest = None if cells is None else set(parse_cells(cells))
    if retest is not None and stored is None:
        from rlcourse.reproduce import stored_results

        stored = stored_results("comparison-table-1")
    table: dict[str, Any] = {}
    for algo, row in ENVIRONMENTS.items():
        table[algo] = {}
        for task, env_id in row.items():
            if retest is not None and (algo, task) not in retest:
                table[algo][task] = _stored_cell(stored or {}, algo, task, episodes)
                continue
            act = load_agent(algo, task)
            if act is None:
                table[algo][task] = None
                continue
            info_key = SCORE_INFO_KEYS.get(task)
            result = evaluate(act, env_id, episodes, TEST_SEED, info_key=info_key)
            if info_key is None:
                mean, std, best = result.mean, result.std, result.max
            else:
                scores = np.array(result.info)
                if np.isnan(scores).any():
                    raise ValueError(f"{env_id} did not report info[{info_key!r}] at the end "
                                     "of every test episode")
                mean, std, best = float(scores.mean()), float(scores.std()), float(scores.max())
            table[algo][task] = {"mean": mean, "max": best, "std": std,
                                 "episodes": result.episodes, "env_id": env_id,
                                 **cell_interval({"mean": mean, "std": std,
                                                  "episodes": result.episodes})}
    table["paper"] = {algo: {task: {**cell, "episodes": PAPER_EPISODES}
                             for task, cell in row.items()}
                      for algo, row in PAPER_TABLE_1.items()}
    if out_dir is not None:
        (Path(out_dir) / "table_1.md").write_text(format_table(table))
    return table


def _stored_cell(stored: dict[str, Any], algo: str, task: str,
                 episodes: int) -> dict[str, Any] | None:
    """The cell ``algo``/``task`` of a stored Table 1, with its environment and interval;
    a ValueError where it was tested on another environment or over another number of
    episodes than this table's."""
    if task not in (stored.get(algo) or {}):
        raise ValueError(f"the stored Table 1 has no cell {algo}:{task}; name it in --cells "
                         "to test it")
    cell = stored[algo][task]
    if cell is None:
        return None
    env_id = ENVIRONMENTS[algo][task]
    if cell.get("env_id", env_id) != env_id:
        raise ValueError(f"the stored cell {algo}:{task} was tested on {cell['env_id']}, but "
                         f"the table now tests {env_id}; name it in --cells to test it again")
    if cell["episodes"] != episodes:
        raise ValueError(f"the stored cell {algo}:{task} is over {cell['episodes']} episodes, "
                         f"this table over {episodes}; name it in --cells to test it again")
    return {**cell, "env_id": env_id, **cell_interval(cell)}


def cell_interval(cell: dict[str, Any]) -> dict[str, Any]:
    """A cell's standard error and 95% interval of its mean, from its mean, its standard
    deviation over the episodes (NumPy's, ``ddof=0``, as ``evaluate`` gives it) and its episode
    count: ``se = std / sqrt(n - 1)`` (the sample standard deviation over ``sqrt(n)``)."""
    import math

    n = int(cell["episodes"])
    se = float(cell["std"]) / math.sqrt(n - 1) if n > 1 else math.inf
    return {"se": se, "ci95": [cell["mean"] - Z_95 * se, cell["mean"] + Z_95 * se]}


def cell_verdicts(table: dict[str, Any]) -> list[dict[str, Any]]:
    """One entry per cell of the report's Table 1 (11), in the table's order:

    ``{"algo", "task", "paper_mean", "env_id", "report_env_id", "same_input", "mean", "se",
    "ci95", "beaten", "within_one_se", "status"}``, where ``status`` is ``"beaten"``,
    ``"short"`` (our mean at or below the report's), ``"different input"`` (tested on another
    input than the report's: not counted) or ``"not trained"``; ``beaten`` is True only for the
    same algorithm on the same input with a higher mean, and ``within_one_se`` marks a beaten
    cell whose margin is less than one standard error. ``env_id`` is the environment the cell
    was tested on (its own record where the table holds one, else ``ENVIRONMENTS``)."""
    verdicts = []
    for algo, row in table["paper"].items():
        for task, published in row.items():
            cell = (table.get(algo) or {}).get(task)
            report_env = REPORT_ENVIRONMENTS[algo][task]
            env_id = (cell or {}).get("env_id") or ENVIRONMENTS[algo][task]
            verdict: dict[str, Any] = {
                "algo": algo, "task": task, "paper_mean": published["mean"], "env_id": env_id,
                "report_env_id": report_env, "same_input": env_id == report_env,
                "mean": None, "se": None, "ci95": None, "beaten": False,
                "within_one_se": False}
            if cell is None:
                verdict["status"] = "not trained"
            else:
                verdict.update(mean=cell["mean"], **cell_interval(cell))
                margin = cell["mean"] - published["mean"]
                verdict["beaten"] = verdict["same_input"] and margin > 0
                verdict["within_one_se"] = verdict["beaten"] and margin < verdict["se"]
                verdict["status"] = ("different input" if not verdict["same_input"]
                                     else "beaten" if verdict["beaten"] else "short")
            verdicts.append(verdict)
    return verdicts


def _interval_text(verdict: dict[str, Any]) -> str:
    low, high = verdict["ci95"]
    return f"{verdict['mean']:.2f} [{low:.2f}, {high:.2f}]"


def summary_line(table: dict[str, Any]) -> str:
    """How many of the report's cells our agents beat (same algorithm, same input), each cell
    with its 95% interval, and where a cell beats the report by less than one standard
    error."""
    verdicts = cell_verdicts(table)

    def name(v: dict[str, Any]) -> str:
        return f"{v['algo'].upper()} {TASKS[v['task']]}"

    beaten = [v for v in verdicts if v["beaten"]]
    parts = [f"Beaten: {len(beaten)} of the report's {len(verdicts)} cells (our mean above "
             "the report's, the same algorithm on the same input; our mean [95% interval] "
             "against the report's mean)"]
    if beaten:
        parts[0] += ": " + "; ".join(
            f"{name(v)} {_interval_text(v)} against {v['paper_mean']:.2f}"
            + (f" (by less than one standard error, {v['se']:.2f})" if v["within_one_se"]
               else "" if v["ci95"][0] > v["paper_mean"] else " (the interval holds the "
               "report's mean)")
            for v in beaten)
    parts[0] += "."
    others = []
    for v in verdicts:
        if v["beaten"]:
            continue
        if v["status"] == "not trained":
            others.append(f"{name(v)} not trained yet")
        elif v["status"] == "different input":
            ours, theirs = (INPUT_NAMES.get(e, e) for e in (v["env_id"], v["report_env_id"]))
            others.append(f"{name(v)} {_interval_text(v)} from {ours}, the report's from "
                          f"{theirs}: a different row, not counted")
        else:
            others.append(f"{name(v)} {_interval_text(v)} against {v['paper_mean']:.2f}")
    if others:
        parts.append("Not beaten: " + "; ".join(others) + ".")
    if any(algo in table for algo in EXTRA_ALGOS):
        parts.append("TD3 is not in the report: its row is ours alone and beats no cell.")
    return " ".join(parts)


def format_table(table: dict[str, Any]) -> str:
    """Markdown: per algorithm and task, our mean +- std (max) beside the report's mean, which
    of our cells beat it (``cell_verdicts``), and the summary line (``summary_line``). TD3's
    row has no report figures; a cell on another input than the report's says so."""
    paper = table["paper"]
    verdicts = {(v["algo"], v["task"]): v for v in cell_verdicts(table)}
    lines = ["| agent | " + " | ".join(TASKS.values()) + " |",
             "|---|" + "---:|" * len(TASKS)]
    episodes: set[int] = set()
    for algo, row in ENVIRONMENTS.items():
        reference = paper.get(algo, {})
        ours = table.get(algo) or {}
        cells = []
        for task in TASKS:
            if task not in row:
                cells.append("n/a")
                continue
            published = reference.get(task)
            beside = "" if published is None else f"paper {published['mean']:.2f}"
            cell = ours.get(task)
            if cell is None:
                cells.append(f"not trained yet ({beside})" if beside else "not trained yet")
                continue
            text = f"{cell['mean']:.2f} +- {cell['std']:.2f} (max {cell['max']:.2f})"
            episodes.add(cell["episodes"])
            verdict = verdicts.get((algo, task))
            if verdict is not None:
                text += f"; {beside}"
                if verdict["status"] == "different input":
                    text += f" from {INPUT_NAMES.get(verdict['report_env_id'], 'another input')}"
                    text += f", ours from {INPUT_NAMES.get(verdict['env_id'], 'another input')}"
                elif verdict["beaten"]:
                    text += " **beaten**" + (" (within one s.e.)" if verdict["within_one_se"]
                                             else "")
            cells.append(text)
        name = algo.upper() + (" (not in the report)" if algo in EXTRA_ALGOS else "")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("")
    counts = "/".join(str(n) for n in sorted(episodes)) or "the"
    lines.append(f"Ours: mean +- std (max) over {counts} greedy test episodes (the report's: "
                 f"{PAPER_EPISODES}); Flappy Bird counts the pipes passed, the other tasks the "
                 "return. 95% intervals: mean +- 1.96 standard errors.")
    lines.append(summary_line(table))
    return "\n".join(lines) + "\n"
