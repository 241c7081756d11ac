"""The research probes of ``benchmarks/research/`` run and report what they promise (tiny budgets)."""

import ast
import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
RESEARCH = ROOT / "benchmarks" / "research"


def run(*args: str, env: dict[str, str] | None = None) -> str:
    environ = None if env is None else {**os.environ, **env}
    result = subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=600, env=environ)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout


def test_each_probe_names_its_own_command():
    """Every probe's docstring exists, and the commands it shows are ``python -m benchmarks.research.<its name>``."""
    probes = sorted(path for path in RESEARCH.glob("*.py") if path.name != "__init__.py")
    assert probes
    for path in probes:
        doc = ast.get_docstring(ast.parse(path.read_text()))
        assert doc, path.name
        for module in re.findall(r"python -m (benchmarks[\w.]*)", doc):
            assert module == f"benchmarks.research.{path.stem}", (path.name, module)


def test_smoke_math():
    """Both algorithms' updates on the noisy quadratic bring the search distribution's location towards the target."""
    out = run("benchmarks.research.smoke_math", "--iterations", "20", "--dim", "5")
    progress = {}
    for line in out.splitlines():
        algo, _, iteration, _, loc_return, _, entropy, *_ = line.split()
        progress.setdefault(algo, []).append((int(iteration), float(loc_return), float(entropy)))
    assert sorted(progress) == ["ephe_rw", "vbppe"]
    for rows in progress.values():
        assert [it for it, _, _ in rows] == [1, *range(2, 21, 2)]
        assert all(np.isfinite(value) for _, loc_return, entropy in rows for value in (loc_return, entropy))
        assert rows[-1][1] > rows[0][1]  # return(loc) = -||loc - target||^2 rose


def test_update_drift_smoke():
    """The seven cases' rows; on pure noise the update narrows the coordinates (the collapse of K = 1 runs)."""
    out = run("benchmarks.research.update_drift", "--dim", "50", "--iterations", "30", "--seeds", "1")
    rows = [line.split("|")[1:-1] for line in out.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert [row[0].strip() for row in rows] == [
        *(name for name in ("noise", "linear", "quadratic10+noise") for _ in range(2)),
        "noise, v_tilde = 1",
    ]
    assert all(np.isfinite(float(cell)) for row in rows for cell in row[2:])
    assert float(rows[0][3]) < 0.0  # noise, independent draws: the irrelevant coordinates' log-scale fell


def test_mirror_symmetry_smoke():
    out = run("benchmarks.research.mirror_symmetry", "--seeds", "1", "--pairs", "4", "--states", "2", "--train-steps", "2000")
    rows = [line.split("|")[1:-1] for line in out.splitlines() if line.startswith("| initial") or line.startswith("| after")]
    assert len(rows) == 2
    for row in rows:
        corr = [float(cell) for cell in row[2:4]]
        diffs = [float(cell) for cell in row[4:6]]
        assert all(-1.0 <= c <= 1.0 for c in corr) and all(d > 0 for d in diffs)


def test_episode_lengths_smoke():
    pytest.importorskip("mujoco")
    args = ["--algo", "vbppe_k2", "--task", "Swimmer-v5", "--steps", "3000", "--rows", "2"]
    out = run("benchmarks.research.episode_lengths", *args)
    rows = [line.split("|")[1:-1] for line in out.splitlines() if re.match(r"\| \d+ \|", line)]
    assert len(rows) >= 2
    for row in rows:
        assert float(row[2]) == 1000.0  # Swimmer's episodes never end early
        assert float(row[4]) == pytest.approx(float(row[3]))  # Swimmer's entry has no alive bonus offset


def test_temperature_binding_smoke():
    out = run("benchmarks.research.temperature_binding", "--variants", "vbppe_J4_K1_R0_Gnone_C_E0.2", "--budget", "2400")
    rows = [line for line in out.splitlines() if line.startswith("| vbppe_J4_K1_R0_Gnone_C_E0.2 | 100 |")]
    assert len(rows) == 3  # the three stretches of the run
    for row in rows:  # the four shares of each stretch sum to 1
        shares = [float(cell) for cell in row.split("|")[4:8]]
        assert sum(shares) == pytest.approx(1.0)


def test_ray_timeline_smoke(tmp_path):
    """The timeline probe on a tiny population: every phase is reported, in order on the evaluation's clock."""
    pytest.importorskip("ray")
    out = tmp_path / "timeline.md"
    run("benchmarks.research.ray_timeline", "--population", "2", "--iterations", "2", "--rounds", "2", "--write", str(out))
    cells = {row.split(" | ")[0].lstrip("| "): row.split(" | ")[1].rstrip(" |") for row in out.read_text().splitlines()[4:]}
    assert len(cells) == 14 and "26 pendulums per worker" in out.read_text()
    assert float(cells["first worker starts"]) <= float(cells["last worker starts"]) < float(cells["last worker ends"])
    assert float(cells["last worker ends"]) <= float(cells["last answer back"]) <= float(cells["evaluation ends"])


def test_pendulum_search_smoke(tmp_path):
    """Two trials of one seed: the first is the enqueued setting, both are scored, and a rerun reuses the study."""
    from benchmarks.research.pendulum_search import BEST_SO_FAR, score, variant

    args = ["benchmarks.research.pendulum_search", "--trials", "2", "--seeds", "1", "--budget", "30000", "--workers", "1"]
    args += ["--output", str(tmp_path)]
    run(*args)
    rows = [line for line in (tmp_path / "study.md").read_text().splitlines() if line.startswith("| ") and "`" in line]
    assert len(rows) == 2 and any(f"`{variant(BEST_SO_FAR)}`" in row for row in rows)
    run(*args)  # resumes: nothing left to do
    assert len([line for line in (tmp_path / "study.md").read_text().splitlines() if "`vbppe_" in line]) == 2
    assert score([-150.0, -250.0]) == pytest.approx(0.5 - 0.02)


def test_thread_determinism_smoke():
    """Two iterations with 1 and 2 torch threads, in two processes: the same population returns."""
    out = run("benchmarks.research.thread_determinism", "--iterations", "2")
    assert "agree bit for bit for all 2 iterations" in out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the probe reads /proc")
def test_flatness_smoke(tmp_path):
    """Three iterations, a row each: the CSV has every size, and the summary compares iteration 2 with 3."""
    out = run(
        "benchmarks.research.flatness",
        *("--iterations", "3", "--compare-at", "2", "--every", "1", "--output", str(tmp_path)),
        env={"TMPDIR": str(tmp_path)},  # the SB3 logs' folder
    )
    assert "RSS at iteration 2" in out and "target within 5%" in out
    lines = (tmp_path / "flatness_seed0.csv").read_text().splitlines()
    assert lines[0].startswith("iteration,seconds,rss_mib,objects,ep_info_buffer,") and len(lines) == 4


def test_reward_model_cost_times_the_regression_inside_the_update():
    """One tiny Pendulum case in process: the regression is timed, within the update, on all its points."""
    from benchmarks.research.reward_model_cost import measure

    result = measure("Pendulum-v1", dict(population_size=4, n_eval_episodes=2), iterations=3, history=1)
    assert result["iterations"] == 2 and result["points"] == 4 * 2
    assert 0.0 < result["regression"] <= result["update"] and 0.0 < result["share"] < 1.0


def test_action_kernel_prototype_reads_actions_on_fixed_states():
    """The prototype's features are the candidates' actions in [-1, 1] on its states; its history has its length."""
    from benchmarks.research.action_kernel import ActionKernelRegression, ActionKernelVBPPE, pendulum_states
    from sb3_vbppe.envs import make_vec_pendulum
    from sb3_vbppe.vbppe import GaussianProcess

    env = make_vec_pendulum(4, seed=0)
    kwargs = dict(population_size=4, n_eval_episodes=1, action_states=8, seed=0)
    model = ActionKernelVBPPE("MlpPolicy", env, reward_model=GaussianProcess(history=2), **kwargs)
    model.learn(3 * 4 * 200)
    regression = model.reward_model
    assert isinstance(regression, ActionKernelRegression) and regression.policy is model.policy
    assert model.n_iterations == 3 and len(regression.feature_history) == 2
    features = regression.features(np.zeros((3, model.policy.n_params)))
    assert features.shape == (3, 8) and np.all(np.abs(features) <= 1.0)
    assert np.array_equal(regression.states, pendulum_states(8))
    assert model.last_iteration is not None and model.last_iteration.reward_fallback is None  # the regression's own fit


def test_step_control_probe_cost_smoke(capsys):
    from benchmarks.research.step_control_probe import cost

    cost(repeats=3)
    assert capsys.readouterr().out.count("us per step") == 4


def test_step_control_probe_cost_in_training_times_the_step_in_a_run():
    pytest.importorskip("mujoco")
    pytest.importorskip("rl_zoo3")
    from benchmarks.research.step_control_probe import cost_in_training

    line = cost_in_training("vbppe_ars_clipup_s02", "Hopper-v5", 0, 6_000)
    iterations = int(line.split(" iterations")[0].rsplit(" ", 1)[1])
    assert iterations >= 2 and "us per iteration" in line
    with pytest.raises(ValueError, match="no step control"):
        cost_in_training("vbppe_ars_eq6", "Hopper-v5", 0, 2_000)


def test_step_control_probe_anchor_offset_runs_with_and_without_the_entry_offset(monkeypatch):
    """Two runs of the anchor from one seed: the first with its ARS entry's offset, the second with none."""
    pytest.importorskip("mujoco")
    pytest.importorskip("cma")
    pytest.importorskip("rl_zoo3")
    import benchmarks.mujoco as mujoco
    from benchmarks.research.step_control_probe import anchor_offset

    used = []

    def fast_evaluate(model, task, seed, env):
        used.append(model.alive_bonus_offset)
        return 1.0, 0.0

    monkeypatch.setattr(mujoco, "evaluate", fast_evaluate)
    lines = anchor_offset("sepcma", "Hopper-v5", 0, 300).splitlines()
    assert used == [-1.0, 0.0]  # Hopper's ARS entry cancels the alive bonus
    assert "alive_bonus_offset -1:" in lines[0] and "alive_bonus_offset 0:" in lines[1]
    assert all(int(line.split(" steps in ")[0].rsplit(" ", 1)[1]) >= 300 for line in lines)


def test_step_control_probe_mujoco_traces_reads_the_run_files(tmp_path):
    """The ablation table: per variant and task, the median final score and the traces' medians at the marks."""
    from benchmarks.mujoco import COLUMNS, TRACE_COLUMNS
    from benchmarks.research.step_control_probe import mujoco_traces

    first, second = tmp_path / "a", tmp_path / "b"
    cases = ((first, "vbppe_csa_d4", (1.0, 2.0)), (second, "vbppe_csa_d4", (9.0, 9.0)), (second, "vbppe", None))
    for folder, algo, factors in cases:
        for seed, final in ((0, 100.0), (1, 300.0)):
            rows = []
            for i, steps in enumerate((0, 500_000, 1_000_000)):
                row = dict.fromkeys(COLUMNS + TRACE_COLUMNS, "")
                row.update(timesteps=steps, eval_return=final if i == 2 else 0.0, entropy_per_param=-0.5 * i)
                if factors is not None:
                    row.update(step_global_factor=factors[seed] * (1 + i), step_path_length=1.0)
                rows.append(row)
            path = folder / "runs" / f"{algo}_Hopper-v5_seed{seed}.csv"
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "w", newline="") as file:
                writer = csv.DictWriter(file, fieldnames=COLUMNS + TRACE_COLUMNS)
                writer.writeheader()
                writer.writerows(rows)
    table = mujoco_traces([first, second], ["Hopper-v5"]).splitlines()
    assert len(table) == 4  # header, rule, vbppe (from the second folder), vbppe_csa_d4 (from the first: it wins)
    vbppe, csa = table[2], table[3]
    assert vbppe.startswith("| vbppe | Hopper-v5 | 2 | 200 |") and "- / -" in vbppe
    # at 100%: entropy -1.0, factor median of 3.0 and 6.0, path 1.0
    assert csa.startswith("| vbppe_csa_d4 | Hopper-v5 | 2 | 200 |") and csa.endswith("-1.00 / 4.50 / 1.00 |")
