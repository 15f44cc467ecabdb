"""Table IV of "Implementation of Deep Reinforcement Learning Algorithms on Racetrack
Environment": average test reward with 0, 3 and 8 other vehicles on the track, for agents
trained with 3.

Our rows come from the shipped run directories (``notebooks/agents/ALGO-LapRacetrack-v0``),
each tested greedily on ``rlcourse/LapRacetrack-v0`` with ``other_vehicles`` set to 0, 3 and
8: 100 episodes per column, seeded ``TEST_SEED + i`` (4 in quick mode). An algorithm whose run
directory is not shipped yet has no row.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rlcourse.reproduce import AGENTS_DIR
from rlcourse.seed_ranges import TEST_SEED

ENV_ID = "rlcourse/LapRacetrack-v0"
TRAFFIC = (0, 3, 8)
PAPER_TABLE_IV: dict[str, dict[str, float]] = {
    "ppo": {"0": 152.0, "3": 126.0, "8": 72.0},
    "ddpg": {"0": 142.0, "3": 38.0, "8": 38.0},
    "a3c": {"0": 92.0, "3": 92.0, "8": 29.0},
}


def shipped_run(algo: str) -> Path:
    """The run directory of the shipped racetrack agent trained by ``algo``."""
    return AGENTS_DIR / f"{algo}-LapRacetrack-v0"


def agent_dirs() -> list[Path]:
    """The run directories of every row, shipped or not, each after the run directories its
    training started from (a curriculum's earlier stages, which are not rows of the table):
    ``--train`` retrains these, earlier stages first."""
    from rlcourse.reproduce.retrain import with_earlier_stages

    return with_earlier_stages(shipped_run(algo) for algo in PAPER_TABLE_IV)


def table_iv(quick: bool = False, out_dir: Path | None = None,
             episodes: int | None = None) -> dict[str, Any]:
    """Test every shipped racetrack agent with 0, 3 and 8 other vehicles.

    Returns:
        ``{algo: {"0": {"mean", "std", "episodes", "ci95"}, "3": ..., "8": ...}, ...,
        "paper": PAPER_TABLE_IV}`` with one entry per algorithm whose run directory is
        shipped; ``ci95`` is the percentile bootstrap interval of the mean over the test
        episodes (``mean_ci95``). With ``out_dir``, also writes ``table_iv.md`` there.
    """
    import rlcourse.envs  # noqa: F401  (registers the racetrack)
    from rlcourse.algos.registry import act_fn_from_checkpoint
    from rlcourse.checkpoints import load_checkpoint
    from rlcourse.evaluation import evaluate

    episodes = episodes or (4 if quick else 100)
    table: dict[str, Any] = {}
    for algo in PAPER_TABLE_IV:
        run_dir = shipped_run(algo)
        if not (run_dir / "model.pt").exists():
            continue
        act = act_fn_from_checkpoint(load_checkpoint(run_dir / "model.pt"), ENV_ID)
        table[algo] = {}
        for vehicles in TRAFFIC:
            score = evaluate(act, ENV_ID, episodes, TEST_SEED,
                             env_kwargs={"other_vehicles": vehicles})
            table[algo][str(vehicles)] = {"mean": score.mean, "std": score.std,
                                          "episodes": score.episodes,
                                          "ci95": mean_ci95(score.returns)}
    table["paper"] = {algo: dict(row) for algo, row in PAPER_TABLE_IV.items()}
    if out_dir is not None:
        (Path(out_dir) / "table_iv.md").write_text(format_table(table))
    return table


def mean_ci95(returns: Any) -> list[float]:
    """The 95% percentile bootstrap interval of the mean of ``returns`` (2,000 resamples,
    seed 0: the same returns give the same interval); a cell is beaten by a margin when its
    lower end is above the paper's mean."""
    from rlcourse.statistics import bootstrap_ci

    low, high = bootstrap_ci([list(returns)], "mean", n_resamples=2_000, seed=0)
    return [float(low), float(high)]


def format_table(table: dict[str, Any]) -> str:
    """Markdown: our mean +- std and its 95% interval beside the paper's number, per algorithm
    and traffic."""
    lines = ["| agent | 0 vehicles | 3 vehicles | 8 vehicles |", "|---|---:|---:|---:|"]
    for algo, paper in table["paper"].items():
        ours = table.get(algo)
        cells = []
        for vehicles in map(str, TRAFFIC):
            if ours is None:
                cells.append(f"- (paper {paper[vehicles]:.0f})")
            else:
                cell = ours[vehicles]
                interval = (f" [{cell['ci95'][0]:.1f}, {cell['ci95'][1]:.1f}]"
                            if "ci95" in cell else "")  # tables stored before it had none
                cells.append(f"{cell['mean']:.1f} +- {cell['std']:.1f}{interval} "
                             f"(paper {paper[vehicles]:.0f})")
        lines.append(f"| {algo.upper()} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
