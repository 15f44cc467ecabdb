"""Table 1 of "Comparing Deep Q-Learning, Asynchronous Advantage Actor Critic, and Deep
Deterministic Policy Gradient" (the DQN/A3C/DDPG comparison report): max, mean and standard
deviation over 100 test episodes of DQN, A3C and DDPG on Flappy Bird, LunarLander,
BipedalWalker and BipedalWalkerHardcore.

Each of our cells comes from a shipped run directory, ``notebooks/agents/ALGO-ENV`` (``ENV`` is
the environment id without its ``rlcourse/`` prefix, e.g. ``dqn-LunarLander-v3``), tested
greedily on the environment ``ENVIRONMENTS[algo][task]`` names: 100 episodes, seeded
``TEST_SEED + i`` (5 in quick mode). On Flappy Bird the report counts pipes, not rewards, so
that cell summarises the game's own score (``info["score"]`` at the end of each episode) rather
than the return. TD3 (lesson 07) is an extra row on the tasks DDPG ran; the report has no TD3.

An agent that is not trained yet is not an error: its cell is ``None`` (JSON ``null``) in our
rows and the formatted table says so. A task an algorithm cannot run (DDPG and TD3 on Flappy
Bird, whose actions are discrete) has no key at all, as in the report.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rlcourse.reproduce import AGENTS_DIR, agent_dir

TEST_SEED = 10_000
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
    # A3C plays Flappy Bird from the game's 12 features.
    "a3c": {"flappy-bird": "rlcourse/FlappyBirdVector-v0",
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
    from rlcourse.reproduce.retrain import earlier_stages

    dirs: list[Path] = []
    for algo, row in ENVIRONMENTS.items():
        for task in row:
            run_dir = shipped_run(algo, task)
            for path in [*earlier_stages(run_dir), run_dir]:
                if path.resolve() not in {d.resolve() for d in dirs}:
                    dirs.append(path)
    return dirs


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


def table_1(quick: bool = False, out_dir: Path | None = None,
            episodes: int | None = None) -> dict[str, Any]:
    """Test every shipped agent of the table and put its cell beside the report's.

    Returns:
        ``{algo: {task: {"mean", "max", "std", "episodes"} or None, ...}, ..., "paper":
        {algo: {task: {"mean", "max", "std", "episodes": 100}}}}`` for every algorithm of
        ``ENVIRONMENTS`` (dqn, a3c, ddpg and the extra td3) and each of its tasks; ``None``
        where that agent is not trained yet. With ``out_dir``, also writes ``table_1.md``
        there.
    """
    import numpy as np

    import rlcourse.envs  # noqa: F401  (registers Flappy Bird and the discrete walkers)
    from rlcourse.evaluation import evaluate

    episodes = episodes or (5 if quick else 100)
    table: dict[str, Any] = {}
    for algo, row in ENVIRONMENTS.items():
        table[algo] = {}
        for task, env_id in row.items():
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
                                 "episodes": result.episodes}
    table["paper"] = {algo: {task: {**cell, "episodes": PAPER_EPISODES}
                             for task, cell in row.items()}
                      for algo, row in PAPER_TABLE_1.items()}
    if out_dir is not None:
        (Path(out_dir) / "table_1.md").write_text(format_table(table))
    return table


def format_table(table: dict[str, Any]) -> str:
    """Markdown: per algorithm and task, our mean +- std (max) beside the report's mean, and
    which of our cells beat it. TD3's cells are set beside the report's DDPG, the algorithm it
    repairs."""
    paper = table["paper"]
    lines = ["| agent | " + " | ".join(TASKS.values()) + " |",
             "|---|" + "---:|" * len(TASKS)]
    beaten: list[str] = []
    episodes: set[int] = set()
    for algo, row in ENVIRONMENTS.items():
        reference_algo = "ddpg" if algo in EXTRA_ALGOS else algo
        reference = paper.get(reference_algo, {})
        label = "paper" if reference_algo == algo else f"paper {reference_algo.upper()}"
        ours = table.get(algo) or {}
        cells = []
        for task in TASKS:
            if task not in row:
                cells.append("n/a")
                continue
            published = reference.get(task)
            beside = "" if published is None else f"{label} {published['mean']:.2f}"
            cell = ours.get(task)
            if cell is None:
                cells.append(f"not trained yet ({beside})" if beside else "not trained yet")
                continue
            text = f"{cell['mean']:.2f} +- {cell['std']:.2f} (max {cell['max']:.2f})"
            episodes.add(cell["episodes"])
            if published is not None:
                wins = cell["mean"] > published["mean"]
                text += f"; {beside}" + (" **beaten**" if wins else "")
                if wins:
                    beaten.append(f"{algo.upper()} {TASKS[task]}" + (
                        "" if reference_algo == algo else f" (against {reference_algo.upper()})"))
            cells.append(text)
        name = algo.upper() + (" (not in the report)" if algo in EXTRA_ALGOS else "")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("")
    counts = "/".join(str(n) for n in sorted(episodes)) or "the"
    lines.append(f"Ours: mean +- std (max) over {counts} greedy test episodes (the report's: "
                 f"{PAPER_EPISODES}); Flappy Bird counts the pipes passed, the other tasks the "
                 "return.")
    lines.append("Cells beating the report's mean: "
                 + (", ".join(beaten) if beaten else "none yet") + ".")
    return "\n".join(lines) + "\n"
