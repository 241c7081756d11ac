"""Packaging promises: version, public names, and the README's test command being the one CI runs."""

import re
import subprocess
from pathlib import Path

import pytest

import sb3_vbppe
import sb3_vbppe.common

ROOT = Path(__file__).resolve().parents[1]


def test_version_single_source():
    assert sb3_vbppe.__version__ == (ROOT / "sb3_vbppe" / "version.txt").read_text().strip()


def test_public_names_exist():
    for module in (sb3_vbppe, sb3_vbppe.common):
        for name in module.__all__:
            assert hasattr(module, name), name


def test_readme_test_command_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    commands = re.findall(r"```bash\n(.+?)\n```", readme)
    test_commands = [c for c in commands if "pytest" in c]
    assert len(test_commands) == 1, test_commands
    test_step = test_commands[0].split("&&")[-1].strip()
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert test_step in ci_lines
    # CI installs the same things, in the same order, as the README's command.
    for step in test_commands[0].split("&&")[:-1]:
        assert step.strip() in ci_lines or step.strip().startswith("python3 -m venv")


def _tracked_text_files() -> dict[str, str]:
    """Path -> text of every file git tracks that exists and is text (binary files such as the figures are skipped)."""
    try:
        listing = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    texts = {}
    for name in listing.decode().split("\0"):
        path = ROOT / name
        if not name or not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data:
            continue
        try:
            texts[name] = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
    # This file spells the patterns it looks for; it is checked by reading, not by itself.
    texts.pop(Path(__file__).resolve().relative_to(ROOT).as_posix(), None)
    return texts


def test_no_tracked_file_points_outside_the_repository():
    """Everything the repository cites must be in it: no notes beside the checkout, no absolute paths of a machine."""
    outside = ["." + "./shared", "ALGORITHM" + ".md", "/" + "work/"]
    hits = [
        f"{name}:{number}: {line.strip()}"
        for name, text in _tracked_text_files().items()
        for number, line in enumerate(text.splitlines(), start=1)
        if any(pattern in line for pattern in outside)
    ]
    assert not hits, "references outside the repository:\n" + "\n".join(hits)


def test_readme_links_the_reading_of_the_paper_and_its_sections_exist():
    """README links docs/algorithm.md; every section of it that a tracked file names (by title or number) exists."""
    doc = ROOT / "docs" / "algorithm.md"
    assert doc.is_file()
    assert "](docs/algorithm.md)" in (ROOT / "README.md").read_text()
    headings = re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? (.+)$", doc.read_text(), flags=re.MULTILINE)
    numbers = {number for number, _ in headings}
    titles = {title.strip() for _, title in headings}
    unresolved = []
    for name, text in _tracked_text_files().items():
        flat = " ".join(text.split())
        for first, second in re.findall(r'docs/algorithm\.md[^"]{0,40}?"(\w[^"]*)"(?: and "(\w[^"]*)")?', flat):
            unresolved += [f"{name}: {title!r}" for title in (first, second) if title and title not in titles]
        unresolved += [f"{name}: §{n}" for n in re.findall(r"docs/algorithm\.md §(\d+(?:\.\d+)?)", flat) if n not in numbers]
    assert not unresolved, "sections of docs/algorithm.md that do not exist:\n" + "\n".join(unresolved)


# --- the module graph ------------------------------------------------------------------------------------------------


def _package_imports() -> dict[str, set[str]]:
    """Module -> the package's modules it imports anywhere (top level, ``TYPE_CHECKING`` blocks, inside functions)."""
    import ast

    package = ROOT / "sb3_vbppe"
    modules = {
        ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): path
        for path in package.rglob("*.py")
    }
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                candidates = [f"{node.module}.{alias.name}" for alias in node.names] + [node.module]
            elif isinstance(node, ast.Import):
                candidates = [alias.name for alias in node.names]
            else:
                continue
            targets |= {c for c in candidates if c in modules and c != name}
        graph[name] = targets
    return graph


def test_no_import_cycles():
    """Not even through TYPE_CHECKING or function-level imports."""
    graph = _package_imports()
    state: dict[str, int] = {}
    cycles = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for target in sorted(graph[node]):
            if state.get(target) == 1:
                cycles.append([*path[path.index(target) :], target] if target in path else [node, target])
            elif target not in state:
                visit(target, [*path, target])
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    # A package's __init__ re-exporting its submodules is not a cycle of the code.
    cycles = [c for c in cycles if not all(m == c[0] or m.startswith(c[0] + ".") or c[0].startswith(m) for m in c)]
    assert not cycles, cycles


def test_the_engine_does_not_import_the_algorithms():
    graph = _package_imports()
    algorithm = ("sb3_vbppe.common.base", "sb3_vbppe.common.policies", "sb3_vbppe.vbppe", "sb3_vbppe.ephe_rw")
    for module, targets in graph.items():
        if module.startswith("sb3_vbppe.rollout"):
            assert not [t for t in targets if t.startswith(algorithm) or t.startswith("sb3_vbppe.distributed")], module


# --- names removed in 0.3.0 ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "old",
    [
        "sb3_vbppe.common.batched",
        "sb3_vbppe.common.rollout",
        "sb3_vbppe.common.evaluation",
        "sb3_vbppe.distributed.jobs",
        "sb3_vbppe.common.reward_models",
        "sb3_vbppe.common.noise_probes",
    ],
)
def test_the_020_modules_are_gone(old):
    """The 0.2.0 shims went in 0.3.0 (CHANGELOG, breaking changes): their names live in sb3_vbppe.rollout."""
    import importlib

    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(old)
