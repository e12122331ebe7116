"""The README's performance table (darkhole_ros.benchmarks.table): rows rendered as one markdown
table under its caption, and put between the README's markers without touching anything else."""

import subprocess
import sys

import pytest
from conftest import ROOT

from darkhole_ros.benchmarks.table import BEGIN, END, Fragment, Row, fragment, render, replace_block

ROWS = [Row("`fqpm` single, one image", 234.0, "µs", "its matrix products", 156.0, "1", 1.3),
        Row("`fqpm` single, batch 64, per image", 226.0, "µs", "its matrix products", 178.0, "1", 1.3)]
ROS = Row("closed-loop step through ROS", 10.98, "ms", "in-process step", 2.32, "1 per node, 2 in process",
          3.5)
SPLIT = Row("SAC gradient update (`sac.yaml`)", 9.9, "ms", "its env step", 2.5, "1")
FORWARD = Row("policy forward pass", 0.0512, "ms", "one env step", 10.8, "2")
MACHINE = "AMD EPYC, 2 cores"


def document(block: str) -> str:
    return f"# Title\n\nprose before\n{BEGIN}\n{block}\n{END}\nprose after\n"


def test_rows_render_as_one_table_under_a_caption():
    fragments = [Fragment("optics", MACHINE, "2025-01-02T10:00+00:00", 0.04, ROWS),
                 Fragment("ros", MACHINE, "2025-01-02T10:05+00:00", None, [ROS, SPLIT, FORWARD])]
    caption, blank, header, rule, *lines = render(fragments).split("\n")
    assert caption == ("Measured on AMD EPYC, 2 cores, 2025-01-02; each benchmark's start (UTC) and the "
                       "cores other processes kept busy while it ran, on average: optics 10:00 (0.04), "
                       "ros 10:05 (unknown).")
    assert blank == ""
    assert header == "| benchmark | figure | threads | measured | divided by | ratio | target (issue) |"
    assert rule == "|---|---|---|---|---|---|---|"
    assert lines == [
        "| optics | `fqpm` single, one image | 1 | 234 µs | its matrix products, 156 µs | 1.50 "
        "| ≤ 1.3 (24): not met |",
        "| optics | `fqpm` single, batch 64, per image | 1 | 226 µs | its matrix products, 178 µs | 1.27 "
        "| ≤ 1.3 (24): **met** |",
        "| ros | closed-loop step through ROS | 1 per node, 2 in process | 11.0 ms "
        "| in-process step, 2.32 ms | 4.73 | ≤ 3.5 (24): not met |",
        "| ros | SAC gradient update (`sac.yaml`) | 1 | 9.90 ms | its env step, 2.50 ms | 3.96 |  |",
        "| ros | policy forward pass | 2 | 0.0512 ms | one env step, 10.8 ms | 0.00474 |  |"]


def test_one_table_needs_one_machine_and_a_fragment():
    with pytest.raises(ValueError, match="^no benchmark fragments"):
        render([])
    other = Fragment("rl", "Intel Xeon, 8 cores", "2025-01-02T10:00+00:00", 0.0, [SPLIT])
    with pytest.raises(ValueError, match="from 2 machines"):
        render([Fragment("optics", MACHINE, "2025-01-02T10:00+00:00", 0.0, ROWS), other])


def test_fragment_round_trip(tmp_path):
    path = tmp_path / "sub" / "optics.json"
    with fragment("optics", path) as rows:
        rows += ROWS
    read = Fragment.read(path)
    assert (read.benchmark, read.rows) == ("optics", ROWS)
    assert read.other_load is None or read.other_load >= 0
    with fragment("optics", None) as rows:  # no file: nothing written
        rows.append(ROS)
    (tmp_path / "bad.json").write_text('{"benchmark": "x"}')
    with pytest.raises(ValueError, match="bad.json: not a benchmark fragment"):
        Fragment.read(tmp_path / "bad.json")


def test_the_block_is_replaced_and_nothing_else():
    before = document("| old | table |\n|---|---|\n| 1 | 2 |")
    after = replace_block(before, "caption\n\n| new |\n|---|")
    assert after == f"# Title\n\nprose before\n{BEGIN}\n\ncaption\n\n| new |\n|---|\n\n{END}\nprose after\n"
    assert replace_block(after, "caption\n\n| new |\n|---|") == after  # idempotent
    empty = replace_block(document(""), "x\n")  # an empty block, a block ending in a newline
    assert empty == f"# Title\n\nprose before\n{BEGIN}\n\nx\n\n{END}\nprose after\n"


@pytest.mark.parametrize(("text", "why"), [
    ("no markers\n", "found 0 and 0"),
    (f"{BEGIN}\nonly the first\n", "found 1 and 0"),
    (f"{BEGIN}\n{END}\n{BEGIN}\n{END}\n", "found 2 and 2"),
    (f"{END}\n{BEGIN}\n", "in the wrong order"),
    (f"text {BEGIN}\n{END}\n", "a marker shares its line"),
])
def test_missing_or_malformed_markers_are_refused_in_one_line(text, why):
    with pytest.raises(ValueError) as error:
        replace_block(text, "table", "README.md")
    assert str(error.value) == f"README.md: needs one line '{BEGIN}' and, after it, one line '{END}' ({why})"


def test_the_command_refuses_a_readme_without_markers_in_one_line(tmp_path):
    path = tmp_path / "optics.json"
    Fragment("optics", MACHINE, "2025-01-02T10:00+00:00", 0.0, ROWS).write(path)
    readme = tmp_path / "README.md"
    readme.write_text("no markers\n")
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark_table.py"), str(path),
                             "--readme", str(readme)], capture_output=True, text=True, check=False)
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and "needs one line" in result.stderr, result.stderr
    assert readme.read_text() == "no markers\n"
    readme.write_text(document("old"))
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark_table.py"), str(path),
                             "--readme", str(readme)], capture_output=True, text=True, check=True)
    assert "| optics | `fqpm` single, one image | 1 | 234 µs" in readme.read_text()
    assert readme.read_text().startswith("# Title\n\nprose before\n") and "old" not in readme.read_text()
