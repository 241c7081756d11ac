"""Every file in ``examples/`` (the code the documentation shows) runs, on tiny budgets.

``learn`` is capped at one iteration (``learn(1)`` runs one whole iteration), except in the examples whose budgets
are already tiny (``UNCAPPED``); everything else runs as written, in a temporary working folder.
The Ray example runs in a subprocess (its own Ray instance, as a user's script would).
"""

import importlib.util
import os
import runpy
import subprocess
import sys
from pathlib import Path

import pytest
import torch as th

from sb3_vbppe.common.base import ParameterExplorationAlgorithm

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
NEEDS = {"ray_pendulum.py": "ray", "mujoco_linear.py": "mujoco", "export.py": "onnxruntime"}
SUBPROCESS = {"ray_pendulum.py"}
UNCAPPED = {"reproducibility.py"}  # a few iterations of the vectorised Pendulum, and it counts them

CAP = """
from sb3_vbppe.common.base import ParameterExplorationAlgorithm

_learn = ParameterExplorationAlgorithm.learn


def _capped(self, total_timesteps, *args, **kwargs):
    return _learn(self, 1, *args, **kwargs)


ParameterExplorationAlgorithm.learn = _capped
"""


def test_examples_exist():
    assert {path.name for path in EXAMPLES} >= {"quickstart.py", "vbppe_pendulum.py", "ephe_rw_pendulum.py"}


@pytest.mark.parametrize(
    "path",
    # The Ray example starts a Ray instance: slow-marked (CI's `python -m pytest` runs it; -m "not slow" skips it)
    [pytest.param(path, marks=[pytest.mark.slow] if path.name in SUBPROCESS else []) for path in EXAMPLES],
    ids=[path.name for path in EXAMPLES],
)
def test_example_runs(path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    need = NEEDS.get(path.name)
    if need and importlib.util.find_spec(need) is None:
        pytest.skip(f"needs the `{need}` extra")
    monkeypatch.chdir(tmp_path)
    threads = th.get_num_threads()
    th.set_num_threads(1)  # as the benchmarks run; small batched forwards are fastest on one thread
    try:
        _run_example(path, tmp_path, monkeypatch)
    finally:
        th.set_num_threads(threads)


def _run_example(path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if path.name in SUBPROCESS:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
        env["OMP_NUM_THREADS"] = "1"  # one torch thread in the learner and the workers, as in process
        # A private local Ray instance (not a cluster that happens to run on this machine), which the example uses
        ray = "import ray\nray.init(address='local', num_cpus=2, include_dashboard=False, log_to_driver=False)\n"
        code = CAP + ray + f"import runpy\nrunpy.run_path({str(path)!r}, run_name='__main__')\n"
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
        assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
        return
    if path.name in UNCAPPED:
        runpy.run_path(str(path), run_name="__main__")
        return
    namespace: dict = {}
    exec(compile(CAP, "<cap>", "exec"), namespace)
    capped = ParameterExplorationAlgorithm.learn
    ParameterExplorationAlgorithm.learn = namespace["_learn"]  # undo the exec's patch; monkeypatch applies it
    monkeypatch.setattr(ParameterExplorationAlgorithm, "learn", capped)
    runpy.run_path(str(path), run_name="__main__")


def test_readme_example_is_the_quickstart():
    """The README's Python example is ``examples/quickstart.py`` (its docstring aside), so it is tested too."""
    import re

    (block,) = re.findall(r"```python\n(.+?)```", (ROOT / "README.md").read_text(), flags=re.DOTALL)
    quickstart = (ROOT / "examples" / "quickstart.py").read_text()
    assert block.strip() == quickstart.split('"""', 2)[2].strip()
