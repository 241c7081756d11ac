"""The built wheel works as a user gets it: installed (not editable) into a fresh venv, used from outside the checkout.

The wheel is built from a copy of the checkout's package files without build isolation (no network: the build
backend, setuptools, is the test environment's own; pip falls back to an isolated build if it is older than 77), then
installed with ``--no-deps`` into a fresh venv in a temporary folder. The dependencies (torch, SB3, gymnasium,
rl_zoo3, ...) are not installed again: a ``.pth`` file in the fresh venv lists the test
environment's site-packages folders. A folder added by a ``.pth`` line is not a site folder, so the ``.pth`` files in
it (among them an editable install's hook, ``pip install -e .``) are not executed, and the checkout stays invisible:
the test checks that ``sb3_vbppe`` is imported from the fresh venv. Everything runs with the temporary folder as the
working directory and without ``PYTHONPATH``. About 20-30 s on 2 cores (the zoo run is most of it).
"""

import importlib.metadata
import importlib.util
import os
import shutil
import site
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

import sb3_vbppe

ROOT = Path(__file__).resolve().parents[1]
# Subprocesses, a build and a fresh venv: slow-marked (CI's `python -m pytest` runs slow tests; -m "not slow" skips them)
pytestmark = pytest.mark.slow

CHECK = """
import importlib.resources, pathlib, sys
import sb3_vbppe
from sb3_vbppe import VBPPE, EPHERW
from sb3_vbppe.envs import make_vec_pendulum

prefix = pathlib.Path(sys.prefix).resolve()
where = pathlib.Path(sb3_vbppe.__file__).resolve()
assert prefix in where.parents, (where, prefix)
assert (where.parent / "py.typed").is_file()
assert sb3_vbppe.__version__ == sys.argv[1], sb3_vbppe.__version__
files = importlib.resources.files("sb3_vbppe") / "zoo" / "hyperparams"
assert {"vbppe.yml", "ephe_rw.yml"} <= {f.name for f in files.iterdir()}
for algo in (VBPPE, EPHERW):
    model = algo("MlpPolicy", make_vec_pendulum(16, seed=0), population_size=4, n_eval_episodes=4, seed=0)
    model.learn(1)
    assert model.n_iterations == 1 and model.num_timesteps == 16 * 200
print("OK", where)
"""


def _site_packages() -> list[str]:
    """The test environment's site-packages folders (where the dependencies are)."""
    folders = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()]
    return list(dict.fromkeys(str(Path(f).resolve()) for f in folders if Path(f).is_dir()))


def _clean_env() -> dict[str, str]:
    """This process's environment without what would make the checkout importable."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["MPLBACKEND"] = "Agg"
    env["OMP_NUM_THREADS"] = "1"  # one torch thread: small forwards are fastest so, and 2 cores are shared
    return env


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # Without network when the test environment has the build backend (the `tests` extra asks for setuptools>=77);
    # otherwise pip builds in an isolated environment, which downloads it
    try:
        isolation = int(importlib.metadata.version("setuptools").split(".")[0]) < 77
    except importlib.metadata.PackageNotFoundError:
        isolation = True
    # A copy of what the build needs, so that no build/ or *.egg-info folder of the checkout leaks into the wheel
    source = tmp_path_factory.mktemp("source")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, source / name)
    shutil.copytree(ROOT / "sb3_vbppe", source / "sb3_vbppe", ignore=shutil.ignore_patterns("__pycache__"))
    out = tmp_path_factory.mktemp("dist")
    command = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(source)]
    command += [] if isolation else ["--no-build-isolation"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=out, env=_clean_env())
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    (path,) = out.glob("sb3_vbppe-*.whl")
    return path


@pytest.fixture(scope="module")
def fresh_venv(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    home = tmp_path_factory.mktemp("venv")
    venv.EnvBuilder(with_pip=False).create(home / "venv")
    python = home / "venv" / "bin" / "python"
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    (Path(purelib) / "_test_dependencies.pth").write_text("\n".join(_site_packages()) + "\n")
    # --ignore-installed: the sb3-vbppe that the .pth makes visible (an editable install) is neither reused nor touched
    install = [
        sys.executable,
        "-m",
        "pip",
        "--python",
        str(python),
        "install",
        "--no-deps",
        "--no-index",
        "--ignore-installed",
    ]
    result = subprocess.run(
        [*install, "-q", str(wheel)], capture_output=True, text=True, timeout=300, cwd=home, env=_clean_env()
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return python


def _run(python: Path, *args: str, cwd: Path) -> str:
    result = subprocess.run([str(python), *args], capture_output=True, text=True, timeout=300, cwd=cwd, env=_clean_env())
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout


def test_wheel_contents(wheel: Path):
    names = set(zipfile.ZipFile(wheel).namelist())
    version = sb3_vbppe.__version__
    assert wheel.name.startswith(f"sb3_vbppe-{version}-py3-none-any")
    for name in ("py.typed", "version.txt", "zoo/hyperparams/vbppe.yml", "zoo/hyperparams/ephe_rw.yml"):
        assert f"sb3_vbppe/{name}" in names, name
    assert f"sb3_vbppe-{version}.dist-info/licenses/LICENSE" in names
    assert not [n for n in names if n.startswith(("tests/", "benchmarks/", "docs/", "examples/"))]


def test_wheel_imports_and_learns_outside_the_checkout(fresh_venv: Path, tmp_path: Path):
    out = _run(fresh_venv, "-c", CHECK, sb3_vbppe.__version__, cwd=tmp_path)
    assert out.startswith("OK") and str(ROOT) not in out


@pytest.mark.skipif(importlib.util.find_spec("rl_zoo3") is None, reason="needs the `zoo` extra")
def test_wheel_zoo_reads_packaged_hyperparameters(fresh_venv: Path, tmp_path: Path):
    args = ["-m", "sb3_vbppe.zoo", "--algo", "vbppe", "--env", "Pendulum-v1", "-n", "3000", "--seed", "0"]
    args += ["--eval-freq", "-1", "-params", "population_size:4", "n_eval_episodes:4", "n_envs:4", "-f", "logs"]
    out = _run(fresh_venv, *args, cwd=tmp_path)
    (line,) = [line for line in out.splitlines() if line.startswith("Loading hyperparameters from:")]
    path = Path(line.split(":", 1)[1].strip()).resolve()
    assert path.name == "vbppe.yml" and fresh_venv.parents[1].resolve() in path.parents, line
    assert (tmp_path / "logs" / "vbppe" / "Pendulum-v1_1" / "Pendulum-v1.zip").is_file()
