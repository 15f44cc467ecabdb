"""RESULTS.md is what `python -m rlcourse.tools.results` writes from the repository's files, and
README.md stays a short front door that links it."""

from __future__ import annotations

import json
import re
from pathlib import Path

from rlcourse.tools import results

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_results_md_is_up_to_date(capsys):
    assert results.main(["--check"]) == 0, (
        "RESULTS.md differs from what its files give: run `python -m rlcourse.tools.results`")
    assert capsys.readouterr().err == ""


def test_check_fails_in_one_line_on_a_stale_or_missing_page(tmp_path, capsys):
    stale = tmp_path / "RESULTS.md"
    stale.write_text(results.render().replace("| DQN |", "| DQN (edited) |", 1))
    assert results.main(["--check", "--out", str(stale)]) == 1
    message = capsys.readouterr().err
    assert message.count("\n") == 1 and "python -m rlcourse.tools.results" in message
    assert results.main(["--check", "--out", str(tmp_path / "missing.md")]) == 1
    capsys.readouterr()
    assert results.main(["--out", str(stale)]) == 0
    assert results.main(["--check", "--out", str(stale)]) == 0


def test_results_md_carries_every_run_sweep_and_table():
    text = (ROOT / "RESULTS.md").read_text()
    for config in sorted((ROOT / "notebooks" / "agents").glob("*/config.json")):
        assert f"`notebooks/agents/{config.parent.name}`" in text, config.parent.name
    for summary in sorted((ROOT / "notebooks" / "agents").glob("comparison-*/summary.json")):
        assert f"`notebooks/agents/{summary.parent.name}`" in text, summary.parent.name
    for heading in ("## The DQN/A3C/DDPG comparison report's Table 1",
                    "## The racetrack paper's Table IV", "## Half-precision weights"):
        assert heading in text


def test_results_md_gives_every_resume_of_a_shipped_run():
    """A run trained across sittings is shipped with its command and each resume (the A3C
    from pixels resumed twice)."""
    text = (ROOT / "RESULTS.md").read_text()
    resumed = 0
    for config_path in sorted((ROOT / "notebooks" / "agents").glob("*/config.json")):
        for resume in json.loads(config_path.read_text()).get("resumes", []):
            resumed += 1
            assert (f"rlcourse train --resume DIR  # at step {resume['at_step']:,}, "
                    f"{resume['utc']}") in text, config_path
    assert resumed >= 2


def test_hand_written_prose_of_the_tool_has_no_numbers():
    """Numbers on the page come from files; the tool's own sentences name things only
    (lessons, tables, figures, algorithms and commands may carry digits)."""
    texts = [results.INTRO, results.AGENTS_TEXT, results.TABLE_1_TEXT, results.TABLE_IV_TEXT,
             results.SWEEPS_TEXT, results.ELSEWHERE_TEXT, *(w for w, _ in results.ELSEWHERE)]
    for text in texts:
        text = re.sub(r"`[^`]*`", "", text)
        text = re.sub(r"\b(?:Tables?|[Ll]essons?|Figures?|Example)\s+[\dIVX.]+"
                      r"(?:\s+and\s+[\dIVX.]+)?", "", text)
        text = re.sub(r"\b(?:TD3|A2C|A3C|float16|float32|Stable-Baselines3)\b", "", text)
        assert not re.search(r"\d", text), text


def test_readme_is_a_short_front_door_that_links_results():
    text = README.read_text()
    assert len(text.splitlines()) < 250
    assert "](RESULTS.md)" in text
    for command in ("make course", "make test"):
        assert f"\n{command} " in text
    makefile = (ROOT / "Makefile").read_text()
    assert "\ncourse: setup\n" in makefile and "\ntest: setup\n" in makefile
    assert "## Measured results" not in text


NUMBER_WORDS = {0: "no", 1: "one", 2: "two", 3: "three", 4: "four"}


def test_readme_counts_table_1_as_the_stored_table_does():
    """The README's count of beaten Table 1 cells is the stored table's, by the rule lesson 09
    and RESULTS.md apply (the same algorithm on the same input)."""
    from rlcourse.reproduce.comparison import cell_verdicts

    table = json.loads((ROOT / "notebooks" / "agents" / "comparison-tables" /
                        "comparison-table-1.json").read_text())
    verdicts = cell_verdicts(table)
    readme = " ".join((ROOT / "README.md").read_text().split())
    beaten = sum(v["beaten"] for v in verdicts)
    close = sum(v["beaten"] and v["within_one_se"] for v in verdicts)
    short = sum(v["status"] == "short" for v in verdicts)
    different = sum(v["status"] == "different input" for v in verdicts)
    assert f"{beaten} of the report's {len(verdicts)} cells are beaten" in readme
    assert f"{close} (A3C" in readme
    assert all(v["task"] == "bipedal-walker-hardcore" for v in verdicts if v["status"] == "short")
    assert f"the {NUMBER_WORDS[short]} hardcore-walker cells are short" in readme
    # each short cell as measured, in the table's order, beside the report's mean
    shortfalls = [v for v in verdicts if v["status"] == "short"]
    assert (", ".join(f"{v['algo'].upper()} {v['mean']:.2f}" for v in shortfalls)
            + " against " + ", ".join(f"{v['paper_mean']:.2f}" for v in shortfalls)) in readme
    # every cell of ours is on the report's input now (A3C plays Flappy Bird from pixels)
    assert different == 0 and "not counted" not in readme


def test_readme_says_what_the_stored_table_iv_beats():
    """The README's claim about the racetrack paper's Table IV is the stored table's: a cell is
    beaten when its whole 95% interval lies above the paper's mean (lesson 08's rule)."""
    table = json.loads((ROOT / "notebooks" / "agents" / "comparison-tables" /
                        "racetrack-table-iv.json").read_text())
    cells = [(table[algo][vehicles]["ci95"][0], mean)
             for algo, row in table["paper"].items() for vehicles, mean in row.items()]
    beaten = sum(low > mean for low, mean in cells)
    readme = " ".join((ROOT / "README.md").read_text().split())
    claim = "all nine of the racetrack paper's Table IV are beaten"
    assert (claim in readme) == (beaten == len(cells) == 9), (beaten, len(cells))
