"""The package's layout rules, read from its own source (README, "Architecture").

* Warp kernels (``kernels/`` and every part's ``kernels*.py``) know nothing of USD.
* ``io/`` never imports Warp; what a job reads before it forks its helper process
  (``helper.py``, ``ssdr/stopping.py`` and the packages above them) imports neither Warp nor OpenUSD.
* The library never imports the command line (``cli.py``, ``commands/``).
* No module imports another module's private (underscore) names.
* No source file is over 700 lines.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "warpskin"
SOURCES = sorted(PACKAGE.rglob("*.py"))
COMMAND_LINE = {PACKAGE / "cli.py", PACKAGE / "__main__.py", *(PACKAGE / "commands").glob("*.py")}


def imported_modules(path: Path) -> list[tuple[str, list[str]]]:
    """``(absolute module, names)`` of every import in a file, relative ones resolved."""
    tree = ast.parse(path.read_text())
    package = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts[:-1])
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, []) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")
            if node.level:
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.append((module, [alias.name for alias in node.names]))
    return found


def test_the_rules_see_the_whole_package():
    assert len(SOURCES) > 40 and PACKAGE / "ssdr" / "kernels_weights.py" in SOURCES


@pytest.mark.parametrize("path", [p for p in SOURCES if p.parent.name == "kernels" or p.stem.startswith("kernels")],
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_kernels_know_nothing_of_usd(path):
    modules = [m for m, _ in imported_modules(path)]
    assert not [m for m in modules if m.split(".")[0] == "pxr" or m.startswith("warpskin.io")], modules


@pytest.mark.parametrize("path", [p for p in SOURCES if p.parent.name == "io"], ids=lambda p: str(p.relative_to(PACKAGE)))
def test_io_knows_nothing_of_warp(path):
    modules = [m for m, _ in imported_modules(path)]
    assert not [m for m in modules if m.split(".")[0] == "warp"], modules


@pytest.mark.parametrize("path", [PACKAGE / "helper.py", PACKAGE / "lazy.py", PACKAGE / "__init__.py",
                                  PACKAGE / "ssdr" / "__init__.py", PACKAGE / "ssdr" / "stopping.py"],
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_what_comes_before_the_helper_imports_neither_warp_nor_usd(path):
    modules = [m.split(".")[0] for m, _ in imported_modules(path)]
    assert "warp" not in modules and "pxr" not in modules, modules


@pytest.mark.parametrize("path", [p for p in SOURCES if p not in COMMAND_LINE], ids=lambda p: str(p.relative_to(PACKAGE)))
def test_the_library_never_imports_the_command_line(path):
    modules = [m for m, _ in imported_modules(path)]
    assert not [m for m in modules if m == "warpskin.cli" or m.startswith("warpskin.commands")], modules


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_private_names_cross_modules(path):
    private = [(m, n) for m, names in imported_modules(path) if m.startswith("warpskin") for n in names
               if n.startswith("_") and not n.startswith("__")]  # fmt: skip
    assert not private


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_source_file_over_700_lines(path):
    assert len(path.read_text().splitlines()) <= 700
