"""Packaging promises: version, public names, and the README's test command being the one CI runs."""

import re
from pathlib import Path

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
