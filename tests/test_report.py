"""`hopper-mjx report`: the docs' tables are what the results files under docs/results/ render.

The tests that change something work on a copy of the pages and the results files in tmp_path,
never on the checkout."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hopper_mjx import report

ROOT = Path(__file__).resolve().parents[1]


def copy_tree(to: Path) -> Path:
    """The report's inputs (every page and every results file), copied under `to`."""
    for page in report.pages(ROOT):
        target = to / page.relative_to(ROOT)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(page, target)
    results = to / report.RESULTS
    results.mkdir(parents=True, exist_ok=True)
    for path in (ROOT / report.RESULTS).glob("*.json"):
        shutil.copy2(path, results / path.name)
    return to


def test_the_committed_pages_are_what_the_results_files_render(capsys) -> None:
    """Running the report on the checkout changes nothing: no table was typed or edited by hand."""
    rendered = report.render_all(ROOT)
    assert rendered, "no pages found"
    stale = [str(page.relative_to(ROOT)) for page, text in rendered.items() if page.read_text() != text]
    assert stale == [], f"run `python -m hopper_mjx.report`: {stale}"
    assert report.main(["--check"]) == 0
    assert capsys.readouterr().out == ""


def test_every_results_file_is_rendered_or_referenced_somewhere() -> None:
    """A results file no page shows is a table the docs lost."""
    text = "".join(page.read_text() for page in report.pages(ROOT))
    names = {path.stem for path in (ROOT / report.RESULTS).glob("*.json")}
    shown = {name for name in names if f"<!-- report: {name} -->" in text}
    assert names == shown


def test_an_edited_results_file_makes_the_check_fail_naming_the_pages(tmp_path: Path, capsys) -> None:
    """Change one number in a copy: --check exits 1 naming every page that shows it (the page's own
    table, and the README's headline, which references it), and writes nothing; the rewrite then
    changes only the text between the markers."""
    root = copy_tree(tmp_path)
    path = root / report.RESULTS / "paper_claims.json"
    data = json.loads(path.read_text())
    assert data["rows"][2][1] == [100, 100]
    data["rows"][2][1] = [99, 100]
    path.write_text(json.dumps(data))
    before = {page: page.read_text() for page in report.pages(root)}

    assert report.main(["--check", "--root", str(root)]) == 1
    out = capsys.readouterr().out
    assert "README.md" in out and "docs/paper-claims.md" in out and "docs/robustness.md" not in out
    assert all(page.read_text() == text for page, text in before.items())

    assert report.main(["--root", str(root)]) == 0
    page = root / "docs" / "paper-claims.md"
    claims = page.read_text()
    assert "| 200 Hz, target held | 99/100 = 99% [95%, 100%] |" in claims
    outside = [report.BLOCK.sub("", text) for text in (claims, before[page])]
    assert outside[0] == outside[1]
    assert report.main(["--check", "--root", str(root)]) == 0


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ("unknown_block", "block 'no_such_table': no results file docs/results/no_such_table.json"),
        ("missing_file", "block 'paper_claims': no results file docs/results/paper_claims.json"),
        ("bad_name", "unknown block name '../secrets'"),
        ("no_provenance", "docs/results/scaling.json: provenance lacks commit"),
        ("unclosed", "docs/scaling.md: block 'scaling' has no <!-- /report --> line"),
        ("stray_close", "docs/scaling.md: a <!-- /report --> line without its opening marker"),
    ],
)
def test_a_block_that_cannot_be_rendered_fails_naming_it(tmp_path: Path, capsys, edit: str, message: str):
    """An unknown block name, a missing results file, a name that is not a file stem, a results file
    without its provenance, a block without its closing marker (placed before another block, which it
    must not swallow) or a closing marker without its block: exit 2 with one line naming the page and
    the block or file, and nothing written."""
    root = copy_tree(tmp_path)
    page = root / "docs" / "scaling.md"
    if edit == "unknown_block":
        page.write_text(page.read_text() + "\n<!-- report: no_such_table -->\n<!-- /report -->\n")
    elif edit == "missing_file":
        (root / report.RESULTS / "paper_claims.json").unlink()
    elif edit == "bad_name":
        page.write_text(page.read_text() + "\n<!-- report: ../secrets -->\n<!-- /report -->\n")
    elif edit == "no_provenance":
        path = root / report.RESULTS / "scaling.json"
        data = json.loads(path.read_text())
        del data["provenance"]["commit"]
        path.write_text(json.dumps(data))
    elif edit == "unclosed":
        page.write_text("<!-- report: scaling -->\n" + page.read_text())
    elif edit == "stray_close":
        page.write_text(page.read_text() + "\n<!-- /report -->\n")
    before = {p: p.read_text() for p in report.pages(root)}

    assert report.main(["--root", str(root)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith("hopper-mjx report: ") and err.count("\n") == 1
    assert all(p.read_text() == text for p, text in before.items())


def test_cells_render_as_the_experiments_print_them(tmp_path: Path) -> None:
    """Success counts as `k/n = rate [95% Wilson interval]` (the formula of evaluate.reporting),
    numbers with thousands separators and the column's decimals, null as '-'."""
    assert report.success_cell(18, 40) == "18/40 = 45% [31%, 60%]"
    assert report.success_cell(0, 100) == "0/100 = 0% [0%, 4%]"
    assert report.format_cell(2880, None, tmp_path) == "2,880"
    assert report.format_cell(0.8, 2, tmp_path) == "0.80"
    assert report.format_cell(1072.6, 1, tmp_path) == "1,072.6"
    assert report.format_cell(None, None, tmp_path) == "-"
    assert report.format_cell("a | b", None, tmp_path) == "a \\| b"


def test_the_report_imports_neither_jax_nor_mujoco() -> None:
    """The report runs in a fraction of a second: it needs neither the simulator nor JAX."""
    code = "import sys, hopper_mjx.report; print(sorted({'jax', 'mujoco', 'numpy'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"
