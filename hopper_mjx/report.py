"""The docs' results tables, rendered from the results files under docs/results/.

A table in README.md, docs/*.md or experiments/README.md is a block between two marker lines:

    <!-- report: NAME -->
    ...the rendered table and its one-line caption...
    <!-- /report -->

NAME is the results file docs/results/NAME.json. Rendering rewrites only the text between the
markers, so the prose around a table stays as written, while the numbers come from one place: a
measurement is recorded once, in its file, with the command, commit, date and machine that gave it.

A results file is JSON:

    {"title": "...",
     "provenance": {"command": "...", "commit": "...", "date": "...", "machine": "...",
                    "version": "the hopper-mjx version that measured it"},
     "columns": ["condition", "mjx", ...],
     "decimals": {"column": 2},          (optional: fixed decimals for that column's floats)
     "rows": [["1000 Hz", [100, 100], ...], ...]}

A cell is a string (as written), a number (thousands separated; a float with the column's decimals,
if given), null ("-"), a success count [k, n] (shown as "k/n = rate [95% Wilson interval]"), or a
reference {"ref": NAME, "row": FIRST CELL, "column": COLUMN} to a cell of another results file, so
that a summary table repeats a number without a second copy of it.

This module imports neither jax nor mujoco: it runs in a fraction of a second, in CI or by hand.
`python -m hopper_mjx.report` rewrites the pages; `--check` writes nothing and exits 1 naming the
pages that would change.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hopper_mjx import files
from hopper_mjx.intervals import success_cell

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path("docs/results")
PAGES = ("README.md", "docs/*.md", "experiments/README.md")
PROVENANCE_KEYS = ("command", "commit", "date", "machine", "version")
OPENER = re.compile(r"^<!-- report: (?P<name>[^\n]*?) -->$", re.MULTILINE)
CLOSER = "<!-- /report -->"
# A block's body never holds another opening marker, so an unclosed block cannot swallow the next one.
BLOCK = re.compile(
    r"^<!-- report: (?P<name>[^\n]*?) -->\n(?P<body>(?:(?!<!-- report:).)*?)^<!-- /report -->$",
    re.MULTILINE | re.DOTALL,
)
NAME = re.compile(r"[a-z0-9_]+")
COMMIT = re.compile(r"[0-9a-f]{7,40}")


class ReportError(Exception):
    """A page or results file the report cannot render; the message names the file and the block."""


def format_number(value: int | float, decimals: int | None = None) -> str:
    """A number with thousands separators, as the tables have always shown them; a column's fixed
    decimals keep a recorded "0.80" from reading as "0.8"."""
    if decimals is not None:
        return f"{value:,.{decimals}f}"
    return f"{value:,}"


def results_path(root: Path, name: str) -> Path:
    """Where a block's results file lives; a name that is not a plain file stem is refused, so that a
    marker cannot point outside docs/results/."""
    if not NAME.fullmatch(name):
        raise ReportError(f"unknown block name {name!r}: names are lower-case letters, digits and _")
    return root / RESULTS / f"{name}.json"


def provenance_here(command: str, machine: str | None = None) -> dict[str, str]:
    """A results file's provenance for a measurement made now, in this checkout: the command, the
    commit (marked "+changes" when the tree differs from it), today's date (UTC), the machine (by
    default its core count and platform) and the version."""
    import datetime
    import platform
    import subprocess

    from hopper_mjx import __version__

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()

    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    if git("status", "--porcelain", "--untracked-files=no"):
        commit += "+changes"
    return {
        "command": command,
        "commit": commit,
        "date": datetime.datetime.now(datetime.UTC).date().isoformat(),
        "machine": machine or f"{os.cpu_count()}-core {platform.machine()} CPU, {platform.system()}",
        "version": __version__,
    }


def load_results(root: Path, name: str) -> dict[str, Any]:
    """Read and check one results file: a missing file, bad JSON, a missing provenance key or a row
    of the wrong width is an error naming the file, not a half-rendered table."""
    path = results_path(root, name)
    if not path.is_file():
        raise ReportError(f"block {name!r}: no results file {path.relative_to(root)}")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ReportError(f"{path.relative_to(root)}: not JSON ({err})") from None
    provenance = data.get("provenance", {})
    missing = [key for key in PROVENANCE_KEYS if not provenance.get(key)]
    if missing:
        raise ReportError(f"{path.relative_to(root)}: provenance lacks {', '.join(missing)}")
    columns = data.get("columns")
    if not columns or not isinstance(data.get("rows"), list):
        raise ReportError(f"{path.relative_to(root)}: needs 'columns' and 'rows'")
    for i, row in enumerate(data["rows"]):
        if len(row) != len(columns):
            raise ReportError(
                f"{path.relative_to(root)}: row {i} has {len(row)} cells for {len(columns)} columns"
            )
    return data


def format_cell(cell: Any, decimals: int | None, root: Path, depth: int = 0) -> str:
    """One cell's text, by the cell's kind (see the module docstring)."""
    if cell is None:
        return "-"
    if isinstance(cell, str):
        return cell.replace("|", "\\|")
    if isinstance(cell, bool):
        raise ReportError(f"a cell is a boolean ({cell}); write it as text")
    if isinstance(cell, int | float):
        return format_number(cell, decimals)
    if isinstance(cell, list) and len(cell) == 2 and all(isinstance(v, int) for v in cell):
        return success_cell(*cell)
    if isinstance(cell, dict) and set(cell) == {"ref", "row", "column"}:
        return referenced_cell(cell, root, depth)
    raise ReportError(f"a cell of unknown kind: {cell!r}")


def referenced_cell(ref: dict[str, str], root: Path, depth: int) -> str:
    """The text of the cell another results file holds, found by its row's first cell and its
    column's name, so that a summary cannot drift from the table it summarises."""
    if depth > 3:
        raise ReportError(f"references nest too deep at {ref!r}")
    data = load_results(root, ref["ref"])
    columns = data["columns"]
    if ref["column"] not in columns:
        raise ReportError(f"reference to {ref['ref']}: no column {ref['column']!r}")
    col = columns.index(ref["column"])
    decimals = data.get("decimals", {})
    for row in data["rows"]:
        if format_cell(row[0], decimals.get(columns[0]), root, depth + 1) == ref["row"]:
            return format_cell(row[col], decimals.get(ref["column"]), root, depth + 1)
    raise ReportError(f"reference to {ref['ref']}: no row {ref['row']!r}")


def caption(provenance: dict[str, str], data_link: str) -> str:
    """The one line under a table that says where its numbers came from and links the file."""
    commit = provenance["commit"]
    if COMMIT.fullmatch(commit):
        commit = f"commit {commit}"
    parts = [f"`{provenance['command']}`", commit, f"hopper-mjx {provenance['version']}", provenance["date"]]
    return "Source: " + " · ".join(parts) + f" · [data]({data_link})"


def render_table(data: dict[str, Any], root: Path) -> list[str]:
    """A results file's rows as Markdown table lines."""
    columns = data["columns"]
    decimals = data.get("decimals", {})
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in data["rows"]:
        pairs = zip(row, columns, strict=True)
        cells = [format_cell(cell, decimals.get(column), root) for cell, column in pairs]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def render_block(name: str, page: Path, root: Path) -> str:
    """The text between one block's markers: its table, a blank line and its caption."""
    data = load_results(root, name)
    link = os.path.relpath(results_path(root, name), page.parent).replace(os.sep, "/")
    return "\n".join([*render_table(data, root), "", caption(data["provenance"], link)]) + "\n"


def render_page(text: str, page: Path, root: Path) -> str:
    """A page with every block rendered anew and everything outside the markers as it was."""

    def replace(match: re.Match[str]) -> str:
        name = match["name"]
        try:
            body = render_block(name, page, root)
        except ReportError as err:
            raise ReportError(f"{page.relative_to(root)}: {err}") from None
        return f"<!-- report: {name} -->\n{body}{CLOSER}"

    check_markers(text, page, root)
    return BLOCK.sub(replace, text)


def check_markers(text: str, page: Path, root: Path) -> None:
    """Every opening marker has its closing one and the reverse, so a typo in a marker is an error
    naming the block rather than a table left stale or prose overwritten."""
    spans = [match.span() for match in BLOCK.finditer(text)]
    for opener in OPENER.finditer(text):
        if not any(start <= opener.start() < end for start, end in spans):
            raise ReportError(f"{page.relative_to(root)}: block {opener['name']!r} has no {CLOSER} line")
    if len(re.findall(f"^{CLOSER}$", text, re.MULTILINE)) != len(spans):
        raise ReportError(f"{page.relative_to(root)}: a {CLOSER} line without its opening marker")


def pages(root: Path) -> list[Path]:
    """The pages the report owns the tables of."""
    found: list[Path] = []
    for pattern in PAGES:
        found.extend(sorted(root.glob(pattern)))
    return found


def render_all(root: Path = ROOT) -> dict[Path, str]:
    """Every page's text with its blocks rendered, by path; reads only, writes nothing."""
    root = Path(root)
    return {page: render_page(page.read_text(), page, root) for page in pages(root)}


def changed(root: Path = ROOT) -> dict[Path, str]:
    """The pages whose blocks differ from what the results files render, with their new text."""
    return {page: text for page, text in render_all(root).items() if page.read_text() != text}


def main(argv: Sequence[str] | None = None) -> int:
    """Rewrite the pages' tables (exit 0), or with --check only name the pages that would change
    (exit 1 if any); a block that cannot be rendered exits 2 with one line naming it."""
    parser = argparse.ArgumentParser(prog="hopper-mjx report", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a page would change")
    parser.add_argument("--root", type=Path, default=ROOT, help="the checkout (default: this one)")
    args = parser.parse_args(argv)
    root = args.root.resolve()
    try:
        stale = changed(root)
    except ReportError as err:
        print(f"hopper-mjx report: {err}", file=sys.stderr)
        return 2
    for page, text in stale.items():
        name = page.relative_to(root)
        if args.check:
            print(f"{name}: tables differ from {RESULTS}/ (run `hopper-mjx report`)")
        else:
            files.write_text(page, text)
            print(f"{name}: tables rewritten")
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
