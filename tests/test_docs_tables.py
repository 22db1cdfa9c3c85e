"""The tables in README.md and docs/ that come from records equal what their command writes
from those records today."""

from __future__ import annotations

from pathlib import Path

import pytest

from mjx_grasp.study import seed_tables

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
README_TABLE = "lift_cpu"


def test_readme_results_table_is_the_one_its_records_write():
    readme = (ROOT / "README.md").read_text()
    report = seed_tables.read_report(RESULTS, README_TABLE)
    assert seed_tables.with_readme_block(readme, report) == readme, (
        f"README.md's results table differs from docs/results/seeds_{README_TABLE}.json; "
        f"run `python experiments/seeds.py --readme {README_TABLE}`")


@pytest.mark.parametrize("name", [README_TABLE, "gpu_schedule_native"])
def test_current_seeds_page_is_the_one_its_records_write(name):
    report = seed_tables.read_report(RESULTS, name)
    assert (RESULTS / f"seeds_{name}.md").read_text() == seed_tables.page(report)


def test_a_readme_without_the_markers_is_refused_naming_them():
    report = seed_tables.read_report(RESULTS, README_TABLE)
    with pytest.raises(ValueError, match="no results table"):
        seed_tables.with_readme_block("# a README\n", report)


def test_the_block_replaces_only_what_lies_between_its_markers():
    report = seed_tables.read_report(RESULTS, README_TABLE)
    begin = seed_tables.README_BEGIN.format(name=README_TABLE)
    stale = f"before\n{begin}\n| seed | old |\n{seed_tables.README_END}\nafter\n"
    fresh = seed_tables.with_readme_block(stale, report)
    assert fresh.startswith("before\n") and fresh.endswith("\nafter\n")
    assert "| old |" not in fresh and "| mean +- 95 % CI |" in fresh


def test_the_robustness_page_shows_the_tables_its_report_writes():
    import json
    import sys

    sys.path.insert(0, str(ROOT / "experiments"))
    import robustness  # noqa: PLC0415

    report = json.loads((RESULTS / "robustness_dwl_ppo_lift.json").read_text())
    page = (ROOT / "docs" / "robustness.md").read_text()
    begin = robustness.PAGE_BEGIN.format(command=report["command"])
    assert begin in page and robustness.PAGE_END in page
    block = page.split(begin, 1)[1].split(robustness.PAGE_END, 1)[0]
    assert block.strip() == robustness.page_tables(report).strip()
