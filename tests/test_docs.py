"""The documentation's promises that need no Sphinx run (CI builds it with ``-W --keep-going -n``, `.ci/run`)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").rglob("*.md"))


def test_cited_results_files_exist():
    """Every ``benchmarks/results/...`` file that a page or the README names (as a number's source) is in the repository."""
    missing = []
    for page in [*PAGES, ROOT / "README.md"]:
        for cited in re.findall(r"benchmarks/results/[\w./-]+", page.read_text()):
            cited = cited.rstrip(".,)")
            if not (ROOT / cited).exists():
                missing.append(f"{page.relative_to(ROOT)}: {cited}")
    assert not missing, "\n".join(missing)


def test_cited_benchmark_commands_exist():
    """Every ``python -m benchmarks...`` that a page, the README or a results page gives names a module of the tree."""
    missing = []
    for page in [*PAGES, ROOT / "README.md", *sorted((ROOT / "benchmarks" / "results").rglob("*.md"))]:
        for module in re.findall(r"python3? -m (benchmarks(?:\.\w+)*)", page.read_text()):
            path = ROOT / module.replace(".", "/")
            if not (path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()):
                missing.append(f"{page.relative_to(ROOT)}: {module}")
    assert not missing, "\n".join(missing)


def test_included_and_literal_files_exist():
    """The ``{include}`` and ``{literalinclude}`` targets (results pages, examples) resolve from their page."""
    missing = []
    for page in PAGES:
        for target in re.findall(r"```\{(?:literal)?include\} (\S+)", page.read_text()):
            if not (page.parent / target).resolve().is_file():
                missing.append(f"{page.relative_to(ROOT)}: {target}")
    assert not missing, "\n".join(missing)


def test_every_example_is_shown_in_the_docs():
    shown = {Path(t).name for page in PAGES for t in re.findall(r"```\{literalinclude\} (\S+)", page.read_text())}
    assert {path.name for path in (ROOT / "examples").glob("*.py")} <= shown


def test_ci_builds_the_docs_with_warnings_as_errors():
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"^\.venv/bin/python -m sphinx -W --keep-going -n -b html docs \S+$", ci, flags=re.MULTILINE)
    assert "twine check --strict dist/*" in ci


#: Tiny budgets for the Python blocks written inline in the pages (text substituted before they run)
INLINE_BUDGETS = {"docs/algorithm.md": {"(20000, J, 1)": "(50, J, 1)"}}


def test_inline_python_blocks_run(capsys):
    """The pages' own Python blocks (the examples are files, shown by literalinclude) run, on tiny budgets."""
    ran = 0
    for page in PAGES:
        name = page.relative_to(ROOT).as_posix()
        for block in re.findall(r"```python\n(.+?)```", page.read_text(), flags=re.DOTALL):
            for old, new in INLINE_BUDGETS.get(name, {}).items():
                assert old in block, (name, old)
                block = block.replace(old, new)
            exec(compile(block, name, "exec"), {"__name__": "__main__"})
            ran += 1
    assert ran >= 1
