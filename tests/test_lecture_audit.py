"""The committed lectures: run top to bottom in one kernel, a true stated run time, every number
in the prose printed by a cell or cited, and no exercise's answer shown.

The checks are rlcourse.tools.audit_lectures's; the second half tests them on small notebooks.
"""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest

from rlcourse.tools import audit_lectures as audit

ROOT = Path(__file__).resolve().parents[1]
LECTURES = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.fixture(scope="module")
def solution_keys() -> dict[str, str]:
    keys: dict[str, str] = {}
    for solution in sorted((ROOT / "solutions").glob("*.ipynb")):
        keys.update(audit.solution_key_lines(solution))
    return keys


def test_there_are_ten_lectures() -> None:
    assert [p.name[:2] for p in LECTURES] == [f"{i:02d}" for i in range(10)]


@pytest.mark.parametrize("lecture", LECTURES, ids=lambda p: p.stem)
def test_lecture_ran_top_to_bottom_in_one_kernel(lecture: Path) -> None:
    assert audit.execution_order_problems(nbformat.read(lecture, as_version=4)) == []


@pytest.mark.parametrize("lecture", LECTURES, ids=lambda p: p.stem)
def test_lecture_states_the_run_time_it_printed(lecture: Path) -> None:
    assert audit.run_time_problems(nbformat.read(lecture, as_version=4)) == []


@pytest.mark.parametrize("notebook", LECTURES + sorted((ROOT / "solutions").glob("*.ipynb")),
                         ids=lambda p: f"{p.parent.name}-{p.stem}")
def test_notebook_states_a_quick_mode_time_within_the_limit(notebook: Path) -> None:
    # The time itself is measured by benchmarks/quick_mode.py (never in a timed test).
    assert audit.quick_time_problems(nbformat.read(notebook, as_version=4)) == []


@pytest.mark.parametrize("lecture", LECTURES, ids=lambda p: p.stem)
def test_every_number_in_the_prose_is_printed_or_cited(lecture: Path) -> None:
    nb = nbformat.read(lecture, as_version=4)
    assert audit.cited_figures_problems(nb) == []
    assert [str(n) for n in audit.unproduced_numbers(nb)] == []


@pytest.mark.parametrize("lecture", LECTURES, ids=lambda p: p.stem)
def test_no_lecture_shows_an_exercise_answer(lecture: Path, solution_keys: dict[str, str]) -> None:
    assert audit.shown_answers(nbformat.read(lecture, as_version=4), solution_keys) == []


def test_solutions_have_key_lines(solution_keys: dict[str, str]) -> None:
    # A broken marker reader would find nothing and let every lecture pass.
    assert len(solution_keys) > 100
    assert "returnadvantages" not in solution_keys


# The audit itself, on small notebooks.

def _notebook(markdown: list[str], outputs: list[str], counts: list[int] | None = None
              ) -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_markdown_cell(text) for text in markdown]
    for i, text in enumerate(outputs):
        cell = nbformat.v4.new_code_cell("print(...)")
        cell.execution_count = counts[i] if counts else i + 1
        cell.outputs = [nbformat.v4.new_output("stream", name="stdout", text=text)]
        nb.cells.append(cell)
    return nb


def _unproduced(markdown: str, printed: str = "", cited: str = "") -> list[str]:
    cells = [markdown] + ([cited] if cited else [])
    return [n.text for n in audit.unproduced_numbers(_notebook(cells, [printed]))]


def test_numbers_with_three_significant_digits_must_be_printed() -> None:
    assert _unproduced("It scored 260.05 and 1,488 s; 475 is solved.") == ["260.05", "1,488", "475"]
    assert _unproduced("It scored 260.05 in 1,488 s.", "mean 260.049, 1487.6 s") == []
    # printed to the precision it is written with, not merely close
    assert _unproduced("It scored 260.05.", "mean 260.1") == ["260.05"]
    assert _unproduced("It scored 260.1.", "mean 260.05") == []


def test_small_numbers_years_references_and_code_are_not_audited() -> None:
    text = ("After 50,000 steps and 200 episodes with 0.99 and 2.5e-4 (Mnih et al., 2015, "
            "Figures 13.1 and 13.2, sections 6.5 (Q-learning) and 11.3, lesson 05) on 2026-12-24 "
            "`--total-steps 123456`, LunarLander-v3 84x84, torch 2.13.0, 50k steps.")
    assert _unproduced(text) == []


def test_percentages_and_times_are_always_audited() -> None:
    found = _unproduced("It was 20% faster, 3 times faster, 16x larger.")
    assert found == ["20%", "3 times", "16x"]
    assert _unproduced("It was 20% faster, 3 times faster, 16x larger.",
                       "fraction 0.2, ratio 3.04, 16.2") == []


def test_a_cited_figure_is_allowed_and_needs_its_source() -> None:
    cited = ("### Cited figures\n\n| figure | source |\n|---|---|\n"
             "| 109.78 | *Deep RL comparison report*, Table 1 |\n")
    assert _unproduced("The report's 109.78 pipes.", cited=cited) == []
    table = "### Cited figures\n\n| figure | source |\n|---|---|\n"
    nb = _notebook(["x", table + "| 109.78 | |\n"], [])
    assert len(audit.cited_figures_problems(nb)) == 1
    nb = _notebook([table + "| 1.5 | seeds/x.pdf |\n"], [])
    assert "title" in audit.cited_figures_problems(nb)[0]


def test_references_cells_are_citations() -> None:
    assert _unproduced("## References\n\nWilliams (1992). Machine Learning 8, 229-256.") == []


def test_execution_order_and_run_time() -> None:
    assert audit.execution_order_problems(_notebook(["x"], ["a", "b"], [1, 2])) == []
    problems = audit.execution_order_problems(_notebook(["x"], ["a", "b", "c"], [1, 2, 2]))
    assert "code cell 3 ran as [2]" in problems[0]
    stated = "**Run time.** Full mode (the default) takes about 5 minutes on a 2-core CPU."
    assert audit.stated_seconds(_notebook([stated], [])) == 300
    assert audit.stated_seconds(_notebook(["In full mode it takes about half a minute."], [])) == 30
    good = _notebook([stated], ["this notebook ran in 287 s (full mode)"])
    assert audit.run_time_problems(good) == []
    slow = _notebook([stated], ["this notebook ran in 400 s (full mode)"])
    assert "400 s" in audit.run_time_problems(slow)[0]
    assert "does not print" in audit.run_time_problems(_notebook([stated], ["done"]))[0]
    assert "states no" in audit.run_time_problems(_notebook(["x"], ["done"]))[0]


def test_quick_mode_time() -> None:
    stated = ("In quick mode (`RLCOURSE_QUICK=1`) every budget shrinks and the notebook runs in "
              "about 13 s (the median of three runs).")
    assert audit.stated_quick_seconds(_notebook([stated], [])) == 13
    assert audit.quick_time_problems(_notebook([stated], [])) == []
    slow = _notebook([stated.replace("13 s", "75 s")], [])
    assert "over the limit of 60 s" in audit.quick_time_problems(slow)[0]
    # a time in another sentence is not the quick-mode time
    vague = _notebook(["In quick mode (`RLCOURSE_QUICK=1`) it is fast. It took about 9 s."], [])
    assert "states no quick-mode time" in audit.quick_time_problems(vague)[0]


def test_a_solution_line_in_a_lecture_is_found(tmp_path: Path) -> None:
    solution = nbformat.v4.new_notebook()
    solution.cells = [nbformat.v4.new_code_cell(
        "def f(x):\n    ### BEGIN SOLUTION\n    ratio = torch.exp(log_probs - old_log_probs)\n"
        "    return ratio\n    ### END SOLUTION\n")]
    path = tmp_path / "s.ipynb"
    nbformat.write(solution, path)
    keys = audit.solution_key_lines(path)
    assert list(keys) == ["ratio=torch.exp(log_probs-old_log_probs)"]
    lecture = nbformat.v4.new_notebook()
    shown = "ratio  =  torch.exp(log_probs -old_log_probs)  # here"
    lecture.cells = [nbformat.v4.new_code_cell(shown)]
    expected = "cell 0: ratio = torch.exp(log_probs - old_log_probs)"
    assert audit.shown_answers(lecture, keys) == [expected]
    lecture.cells = [nbformat.v4.new_code_cell("ratio = torch.exp(new - old)")]
    assert audit.shown_answers(lecture, keys) == []
