"""The benchmark scripts run and write what they promise (tiny budgets)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str) -> str:
    result = subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout


def test_train_main_job(tmp_path):
    out = run("benchmarks.train", "--iterations", "2", "--print-every", "1", "--output", str(tmp_path))
    assert "ensemble policy u*" in out and "mean-parameter policy" in out
    from sb3_vbppe import VBPPE

    saved = VBPPE.load(tmp_path / "vbppe_pendulum_seed0.zip")
    assert saved.n_iterations == 2 and saved.num_timesteps == 2 * 26 * 26 * 200


def test_paper_experiment_smoke_and_resume_from_the_archive(tmp_path):
    """
    The paper's experiment on a tiny budget: its tables, curves and figures. Packed into runs.tar.xz, the curves are
    read as before, and a rerun skips them and only rebuilds the report (one subprocess run fewer than two tests).
    """
    pytest.importorskip("matplotlib")
    from benchmarks._runs import ARCHIVE, finished_runs, load_curves, pack

    args = ["benchmarks.paper", "--iterations", "3", "--eval-every", "2", "--max-seeds", "1", "--workers", "1"]
    out = run(*args, "--output", str(tmp_path))
    assert "Table I" in out and "Table II" in out
    names = ["ephe_rw_seed0", "vbppe_printed_seed0", "vbppe_seed0"]
    for name in names:
        assert (tmp_path / "curves" / f"{name}.csv").exists()
    assert (tmp_path / "fig1_reward.png").exists() and (tmp_path / "fig2_entropy.png").exists()
    before = load_curves(tmp_path)
    assert pack(tmp_path) == [f"curves/{name}.csv" for name in names] and (tmp_path / ARCHIVE).exists()
    assert not (tmp_path / "curves" / "vbppe_seed0.csv").exists() and (tmp_path / "curves" / "timing.csv").exists()
    assert finished_runs(tmp_path) == set(names)
    after = load_curves(tmp_path)
    assert list(after) == list(before) and after["vbppe"][0].keys() == before["vbppe"][0].keys()
    for run_name in before:
        for column, values in before[run_name][0].items():
            np.testing.assert_array_equal(after[run_name][0][column], values)
    # A rerun skips what finished and only rebuilds the report, from the archive.
    rerun = run(*args, "--output", str(tmp_path))
    assert "0 runs to do" in rerun and "Table I" in rerun


def test_last_100_is_the_papers_metric():
    """The mean over the iterations after the last minus 100, skipping iterations without a measurement."""
    from benchmarks._runs import last_100

    iteration = np.arange(1.0, 251.0)
    evaluated = np.where(iteration % 10 == 0, iteration, np.nan)
    curve = {"iteration": iteration, "eval": evaluated, "every": iteration}
    assert last_100(curve, "every") == pytest.approx(np.mean(np.arange(151, 251)))
    assert last_100(curve, "eval") == pytest.approx(np.mean(np.arange(160, 251, 10)))


@pytest.mark.parametrize("folder", ["paper", "paper_hot_path", "paper_second_machine"])
def test_committed_paper_curves_give_their_tables(folder):
    """The per-seed lines of each committed tables.md, recomputed from the curves in its runs.tar.xz."""
    from benchmarks._runs import last_100, load_curves
    from benchmarks.paper import RUNS

    out = ROOT / "benchmarks" / "results" / folder
    expected = [line for line in (out / "tables.md").read_text().splitlines() if line.startswith("- ")]
    lines = []
    for run_name, curves in load_curves(out, RUNS).items():
        for seed, d in enumerate(curves):
            lines.append(
                f"- {run_name} seed {seed}: {last_100(d, 'eval_ensemble'):.1f} / {last_100(d, 'eval_mean_policy'):.1f} / "
                f"{last_100(d, 'population_return'):.1f} / {last_100(d, 'entropy_per_param'):.3f}"
            )
    assert lines == expected and len(lines) >= 10


def test_mujoco_benchmark_smoke(tmp_path):
    """Every algorithm and a VBPPE variant for a few thousand steps, the rliable report and its figures, the resume."""
    pytest.importorskip("mujoco")
    pytest.importorskip("rliable")
    pytest.importorskip("sb3_contrib")
    pytest.importorskip("rl_zoo3")
    args = ["benchmarks.mujoco", "--smoke", "--workers", "1", "--tasks", "Hopper-v5", "--output", str(tmp_path)]
    out = run(*args, "--algos", "vbppe", "ephe_rw", "ars", "vbppe_k2i")
    assert "Aggregate over Hopper-v5" in out
    for algo in ("vbppe", "ephe_rw", "ars", "vbppe_k2i"):
        assert (tmp_path / "runs" / f"{algo}_Hopper-v5_seed0.csv").exists()
        assert re.search(rf"\| Hopper-v5 \| [234]e\+03 \| {algo} \| 1 \|", out), algo  # the steps run: 2,000 + overshoot
    assert (tmp_path / "performance_profile.png").exists() and (tmp_path / "sample_efficiency.png").exists()
    assert "0 runs to do" in run(*args)


def test_sample_efficiency_smoke(tmp_path):
    pytest.importorskip("matplotlib")
    args = ["benchmarks.sample_efficiency", "--variants", "vbppe_J4_K4", "ephe_rw_J4_K4_L2", "--seeds", "1"]
    out = run(*args, "--budget", "32000", "--eval-every", "16000", "--workers", "1", "--output", str(tmp_path))
    assert "vbppe_J4_K4" in out and "ephe_rw_J4_K4_L2" in out
    assert (tmp_path / "curves.png").exists() and (tmp_path / "table.md").exists()


def test_sample_efficiency_ars_baseline(tmp_path):
    """The zoo's ARS on Pendulum: evaluated on the protocol's episodes at the marks and at the end, its table row."""
    pytest.importorskip("matplotlib")
    pytest.importorskip("sb3_contrib")
    pytest.importorskip("rl_zoo3")
    from benchmarks._runs import read_curve
    from benchmarks.sample_efficiency import ARS_VARIANT, population_and_episodes

    assert population_and_episodes(ARS_VARIANT) == (8, 1)
    args = ["benchmarks.sample_efficiency", "--variants", ARS_VARIANT, "--seeds", "1", "--first-seed", "3"]
    out = run(*args, "--budget", "16000", "--eval-every", "6400", "--workers", "1", "--output", str(tmp_path))
    assert re.search(rf"\| {ARS_VARIANT} \| 1 \|", out)
    curve = read_curve(tmp_path / "curves" / f"{ARS_VARIANT}_seed3.csv")
    evaluated = curve["timesteps"][~np.isnan(curve["u_star"])]
    # 1,600 steps per update (8 episodes of 200): evaluated at the first update start after 6,400 and 12,800, and at the end
    assert evaluated.tolist() == [6400, 12800, 16000]
    assert np.all(curve["u_star"][~np.isnan(curve["u_star"])] < 0)
    assert "0 runs to do" in run(*args, "--budget", "16000", "--eval-every", "6400", "--output", str(tmp_path))


def test_named_settings_build_and_their_recorded_token_names_are_the_same_settings():
    """Every named variant builds; where it names the token spelling of its recorded runs, that gives the same model."""
    from benchmarks.research import variant_tokens
    from benchmarks.sample_efficiency import n_envs_of, settings
    from benchmarks.variants import VARIANTS
    from sb3_vbppe.envs import make_vec_pendulum

    def build(name):
        _, algo, kwargs = settings(name)
        population, episodes = kwargs.get("population_size", 26), kwargs.get("n_eval_episodes", 26)
        return algo("MlpPolicy", make_vec_pendulum(n_envs_of(kwargs, population, episodes)), seed=0, **kwargs)

    for name, entry in VARIANTS.items():
        model = build(name)
        if "recorded_as" in entry:
            old = build(entry["recorded_as"])
            assert type(old) is type(model) and old.reward_model == model.reward_model, name
            for key in ("population_size", "n_eval_episodes", "kl_bound", "ess_fraction", "common_random_numbers"):
                assert getattr(old, key) == getattr(model, key), (name, key)
    assert variant_tokens.variant_kwargs("vbppe_J26_K1_R0_Gnone_C")["reward_model"].__class__.__name__ == "SampleMean"
    with pytest.raises(ValueError, match=r"retired in 0\.3\.0"):
        settings("vbppe_J4_K1_R0_Gnone_C_N_P2")
    with pytest.raises(ValueError, match="neither a named variant"):
        settings("no_such_variant")


def test_sample_efficiency_runs_a_named_setting_with_a_step_control(tmp_path):
    """A named setting with probes and a step control: its envs (J + probes), its curve, and a resume."""
    pytest.importorskip("matplotlib")
    from benchmarks import variants

    variants.VARIANTS["tiny_csa"] = dict(
        algo="vbppe",
        population_size=4,
        n_eval_episodes=1,
        common_random_numbers=True,
        reward_model="PooledNoise(probes=2)",
        step_control="CumulativeStepSize()",
    )
    try:
        from benchmarks.sample_efficiency import run_one

        summary = run_one(("tiny_csa", 0, 4800, 2400, tmp_path))
    finally:
        del variants.VARIANTS["tiny_csa"]
    assert "tiny_csa seed 0" in summary and (tmp_path / "curves" / "tiny_csa_seed0.csv").exists()


def test_mujoco_benchmark_ray_flags_fail_early():
    """``--ray-workers`` with ``--workers > 1`` and no cluster address: an argparse error naming ``--ray-address``."""
    bad = subprocess.run(
        [sys.executable, "-m", "benchmarks.mujoco", "--workers", "2", "--ray-workers", "2"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode != 0 and "--ray-address" in bad.stderr


# The MuJoCo benchmark's runs on 1 and 2 Ray workers: tests/test_distributed.py (its shared Ray instance).


def test_scaling_benchmark_smoke(tmp_path):
    """
    The trained-Hopper case (a tiny pretraining) and the large Pendulum case on 2 Ray workers: the table and the
    efficiency model. (The other two cases are these with other settings; each case costs its Ray workers' start.)
    """
    pytest.importorskip("ray")
    pytest.importorskip("mujoco")
    out = tmp_path / "scaling.md"
    args = ["benchmarks.scaling", "--repeats", "1", "--hopper-iterations", "1", "--pendulum-iterations", "1"]
    args += ["--cases", "hopper-trained", "pendulum-large"]
    run(*args, "--hopper-pretrain-steps", "2000", "--pendulum-large-population", "4", "--write", str(out))
    text = out.read_text()
    for case in ("| hopper-trained |", "| pendulum-large |"):
        assert text.count(case) == 2, case  # in-process and Ray
    assert "| hopper |" not in text and "| pendulum |" not in text
    assert "Expected efficiency for `hopper-trained`" in text and "--chunks-per-worker 4" in text


def test_scaling_models_against_closed_forms():
    """Amdahl's law and the whole-episodes efficiency model at their limits and one worked case."""
    from benchmarks.scaling import expected_efficiency, ideal_ratio

    assert ideal_ratio(rollout=1.0, learner=0.0, workers=4) == pytest.approx(4.0)  # nothing serial: linear
    assert ideal_ratio(rollout=0.0, learner=1.0, workers=4) == pytest.approx(1.0)  # all serial: no gain
    assert ideal_ratio(rollout=0.8, learner=0.2, workers=2) == pytest.approx(1.0 / (0.2 + 0.4))
    # 10 episodes of 1 s on 4 workers: 3 rounds of episodes (ceil) against the ideal 2.5, no fixed costs.
    assert expected_efficiency(1.0, 0.0, 0.0, episodes=10, workers=4) == pytest.approx(2.5 / 3.0)
    assert expected_efficiency(1.0, 0.5, 0.5, episodes=8, workers=4) == pytest.approx(2.0 / 3.0)


def test_multi_seed_tuning_smoke(tmp_path):
    """Two trials of two seeds each on a tiny budget; the study resumes (no trial added when enough are done)."""
    pytest.importorskip("optuna")
    pytest.importorskip("mujoco")
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    args = ["benchmarks.tune", "--env", "InvertedDoublePendulum-v5", "--trials", "2", "--steps", "300"]
    args += ["--seeds", "101", "102", "--eval-episodes", "1", "--startup-trials", "1", "--storage", storage]
    out = run(*args, "--study", "smoke")
    assert out.count("seed 101:") == 2 and "best: trial" in out
    assert (tmp_path / "smoke_trials.csv").exists()
    assert "seed 101:" not in run(*args, "--study", "smoke")


def test_tuning_enqueues_the_packaged_entry(tmp_path):
    """``--enqueue-entry`` runs the hand-set entry itself as the study's first trial, once."""
    optuna = pytest.importorskip("optuna")
    pytest.importorskip("mujoco")
    from benchmarks.tune import entry_params

    expected = {"population_size": 16, "n_eval_episodes": 4, "kl_bound": 0.5, "ess_fraction": 0.5, "init_std": 0.25}
    assert entry_params("vbppe", "Swimmer-v5") == dict(
        expected,
        net_arch="linear",
        normalize_observations=True,
        mirrored_sampling=False,
        step_control="none",
        reward_model="replicates",
    )
    assert entry_params("ephe_rw", "Hopper-v5")["min_std"] == 1e-3
    tuned = entry_params("vbppe", "InvertedDoublePendulum-v5")
    assert tuned["net_arch"] == "small" and tuned["normalize_observations"] is False
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    args = ["benchmarks.tune", "--env", "InvertedDoublePendulum-v5", "--trials", "1", "--steps", "300"]
    args += ["--seeds", "101", "--eval-episodes", "1", "--storage", storage, "--study", "entry", "--enqueue-entry"]
    run(*args)
    trials = optuna.load_study(study_name="entry", storage=storage).trials
    assert len(trials) == 1 and trials[0].user_attrs["entry"] is True
    assert trials[0].params == entry_params("vbppe", "InvertedDoublePendulum-v5")
    # --enqueue: a trial of given raw parameters next (a resumed study with one more trial wanted)
    given = dict(tuned, population_size=17, kl_bound=1.5)
    args[args.index("--trials") + 1] = "2"
    run(*args, "--enqueue", json.dumps(given))
    trials = optuna.load_study(study_name="entry", storage=storage).trials
    assert len(trials) == 2 and trials[1].params == given and trials[1].user_attrs["enqueued"] is True


def test_tuning_scores_the_model_within_the_budget():
    """``WithinBudget`` restores the model of the last iteration start within the budget: the same parameters as a
    run of the same seed that stops at that boundary, and other than the final model's."""
    import torch

    from benchmarks.mujoco import build
    from benchmarks.tune import WithinBudget, train_and_score

    budget = 5_000  # Pendulum: J = 4 candidates, K = 4 episodes of 200 steps each -> 3,200 steps an iteration
    overrides = {"population_size": 4, "n_eval_episodes": 4, "n_envs": 4}
    model, env = build("vbppe", "Pendulum-v1", 3, overrides=overrides)
    snapshot = WithinBudget(budget)
    model.learn(budget, callback=snapshot)
    assert model.num_timesteps > budget and 0 < snapshot.saved_at <= budget
    restored = snapshot.restore(model, env)
    assert restored.num_timesteps == snapshot.saved_at
    short, short_env = build("vbppe", "Pendulum-v1", 3, overrides=overrides)
    short.learn(snapshot.saved_at)
    assert short.num_timesteps == snapshot.saved_at
    restored_state, final_state = restored.policy.state_dict(), model.policy.state_dict()
    for (name, tensor), short_tensor in zip(restored_state.items(), short.policy.state_dict().values(), strict=True):
        torch.testing.assert_close(tensor, short_tensor, rtol=0, atol=0, msg=name)
    assert any(not torch.equal(restored_state[name], final_state[name]) for name in restored_state)
    with pytest.raises(ValueError, match="score must be one of"):
        train_and_score("vbppe", "Pendulum-v1", overrides, 3, budget, 1, score="best")
    env.close()
    short_env.close()


def test_performance_profile_legend_names_each_line():
    """Each legend entry of the performance profile has its own algorithm's line colour (the bands have no entry)."""
    pytest.importorskip("rliable")
    import matplotlib.pyplot as plt

    from benchmarks.mujoco import performance_profile_figure

    rng = np.random.default_rng(0)
    scores = {name: rng.uniform(low, low + 0.3, size=(5, 3)) for name, low in [("a", 0.0), ("b", 0.5), ("c", 1.0)]}
    fig = performance_profile_figure(scores, reps=20)
    ax = fig.axes[0]
    legend = ax.get_legend()
    labels = [text.get_text() for text in legend.get_texts()]
    colours = {line.get_label(): line.get_color() for line in ax.get_lines()}
    assert labels == ["a", "b", "c"]
    for label, handle in zip(labels, legend.legend_handles, strict=True):
        assert handle.get_color() == colours[label]
    plt.close(fig)


def test_mujoco_final_scores_from_a_run_log(tmp_path):
    """``--import-log``: the last report of each run wins, except in sections that say their runs are not in the table."""
    from benchmarks import mujoco

    log = "\n".join(
        [
            "60 runs to do with 2 workers",
            "done: vbppe Swimmer-v5 seed 0: 336 s, final 342.9  [337 s]",
            "done: vbppe InvertedDoublePendulum-v5 seed 0: 169 s, final 9352.6  [506 s]",
            "# 09:46: seed 0 with an offset (these two runs are not in the table)",
            "done: vbppe Hopper-v5 seed 0: 900 s, final 629.7  [900 s]",
            "# 11:26: the tuned entry",
            "done: vbppe InvertedDoublePendulum-v5 seed 0: 150 s, final 200.5  [150 s]",
            "# 12:00: a later section",
            "done: vbppe InvertedDoublePendulum-v5 seed 0: 99 s, final 1.0  [99 s]",
            "done: vbppe Hopper-v5 seed 0: 1000 s, final 1027.5  [1000 s]",
            "done: ars Swimmer-v5 seed 0: 637 s, final -208.5  [973 s]",
        ]
    )
    assert mujoco.finals_from_log(log) == [
        ("ars", "Swimmer-v5", 0, -208.5, 637),
        ("vbppe", "Hopper-v5", 0, 1027.5, 1000),
        ("vbppe", "InvertedDoublePendulum-v5", 0, 200.5, 150),
        ("vbppe", "Swimmer-v5", 0, 342.9, 336),
    ]
    (tmp_path / "run.log").write_text(log)
    out = tmp_path / "study"
    mujoco.import_log(out, tmp_path / "run.log")
    runs = mujoco.load_runs(out)
    assert set(runs) == {
        ("vbppe", "Swimmer-v5"),
        ("vbppe", "InvertedDoublePendulum-v5"),
        ("vbppe", "Hopper-v5"),
        ("ars", "Swimmer-v5"),
    }
    assert runs["vbppe", "InvertedDoublePendulum-v5"][0]["eval_return"].tolist() == [200.5]
    assert runs["ars", "Swimmer-v5"][0]["timesteps"].tolist() == [mujoco.TASKS["Swimmer-v5"]]
    # A run's curve takes the place of its recorded final score.
    mujoco.write_rows(
        out / "runs" / "vbppe_Swimmer-v5_seed0.csv",
        mujoco.COLUMNS,
        [dict(timesteps=2_000_000, eval_return=300.0, eval_std=1.0, eval_mean_policy=299.0, wall_seconds=5.0)],
    )
    assert mujoco.load_runs(out)["vbppe", "Swimmer-v5"][0]["eval_return"].tolist() == [300.0]


def test_mujoco_names_of_the_same_run_share_its_file(tmp_path):
    """A variant equal to another on a task (class and entry) reads the other's run there, and is not run again."""
    pytest.importorskip("rl_zoo3")
    from benchmarks import mujoco

    twins = mujoco.same_runs()
    assert twins["vbppe_ars_clipup_tuned", "Hopper-v5"] == ("vbppe_ars_clipup_s02",)
    assert twins["vbppe_ars_clipup_tuned", "HalfCheetah-v5"] == ("vbppe_ars_clipup",)
    assert ("vbppe", "Hopper-v5") not in twins and ("ephe_rw_ars_clipup", "Hopper-v5") not in twins  # EPHE-RW's class
    row = [dict(timesteps=3_000_000, eval_return=3000.0, eval_std=1.0, eval_mean_policy=2990.0, wall_seconds=5.0)]
    out = tmp_path / "study"
    mujoco.write_rows(out / "runs" / "vbppe_ars_clipup_s02_Hopper-v5_seed0.csv", mujoco.COLUMNS, row)
    # a name with no run of its own in the folder shows no twin's rows (it would be a partial algorithm's)
    assert set(mujoco.load_runs(out)) == {("vbppe_ars_clipup_s02", "Hopper-v5")}
    mujoco.write_rows(out / "runs" / "vbppe_ars_clipup_tuned_Swimmer-v5_seed0.csv", mujoco.COLUMNS, row)
    runs = mujoco.load_runs(out)
    assert runs["vbppe_ars_clipup_tuned", "Hopper-v5"][0]["eval_return"].tolist() == [3000.0]
    assert ("vbppe_ars_clipup", "Swimmer-v5") not in runs
    # the runner counts the twin's run as made
    assert set(mujoco.twin_files({"vbppe_ars_clipup_s02_Hopper-v5_seed0.csv": ""})) == {
        "vbppe_ars_clipup_tuned_Hopper-v5_seed0.csv"
    }
    # a name's own file is never replaced by its twin's
    own = [dict(row[0], eval_return=1.0)]
    mujoco.write_rows(out / "runs" / "vbppe_ars_clipup_tuned_Hopper-v5_seed0.csv", mujoco.COLUMNS, own)
    assert mujoco.load_runs(out)["vbppe_ars_clipup_tuned", "Hopper-v5"][0]["eval_return"].tolist() == [1.0]


def test_mujoco_packaged_entries_are_runs_of_named_settings():
    """The packaged VBPPE entries are the benchmark's names: 0.4.0's MuJoCo entries are the evaluated ARS-like setting."""
    pytest.importorskip("rl_zoo3")
    from benchmarks import mujoco
    from sb3_vbppe.zoo import load_entry

    for task in mujoco.TASKS:
        names = mujoco.packaged_names("vbppe", task)
        if task in mujoco.VBPPE_0_3_ENTRIES:
            assert "vbppe_ars_clipup_tuned" in names and "vbppe" not in names, task
            assert load_entry("vbppe", task)["step_control"].startswith("ClipUpStep(")
        else:
            assert names[0] == "vbppe" and "vbppe_ars_clipup_tuned" not in names, task
        assert mujoco.packaged_names("ephe_rw", task)[0] == "ephe_rw"
    # a tuning trial (benchmarks.tune) starts from the packaged entry; with common random numbers its own J * K envs
    trial, env = mujoco.build("vbppe", "Hopper-v5", 0, overrides=dict(population_size=10), packaged=True)
    assert env.num_envs == 10 and trial.common_random_numbers and trial.population_size == 10
    assert repr(trial.step_control) == load_entry("vbppe", "Hopper-v5")["step_control"]
    env.close()
    # the benchmark's `vbppe` keeps 0.3.0's entry, which its recorded runs used (and every variant is built on)
    hopper = mujoco.zoo_entry("vbppe", "Hopper-v5")
    assert hopper["n_eval_episodes"] == 4 and hopper["init_std"] == 0.25 and "step_control" not in hopper
    assert mujoco.zoo_entry("vbppe", "Walker2d-v5")["alive_bonus_offset"] == -1
    assert mujoco.zoo_entry("vbppe", "Swimmer-v5") == load_entry("vbppe", "Swimmer-v5")


def test_mujoco_packaged_report_reads_each_task_from_the_name_that_runs_its_entry(tmp_path):
    pytest.importorskip("rliable")
    pytest.importorskip("rl_zoo3")
    from benchmarks import mujoco

    out = tmp_path / "study"
    (out / "runs").mkdir(parents=True)
    (out / "random_scores.csv").write_text("task,random\n" + "".join(f"{t},0.0\n" for t in mujoco.TASKS))
    for task in mujoco.TASKS:
        for name, fraction in ((mujoco.packaged_names("vbppe", task)[-1], 0.5), ("vbppe", 0.1), ("ars", 0.25)):
            for seed in range(2):
                row = dict(timesteps=1, eval_return=fraction * mujoco.REFERENCE_SCORES[task], eval_std=0.0,
                           eval_mean_policy=0.0, wall_seconds=1.0)  # fmt: skip
                mujoco.write_rows(out / "runs" / f"{name}_{task}_seed{seed}.csv", mujoco.COLUMNS, [row])
    text = mujoco.packaged_report([out], reps=50)
    # VBPPE's packaged entry: 0.5 on the tasks of 0.4.0's entries (their variant's runs), 0.1 (0.3.0's) on the others
    share = len(mujoco.VBPPE_0_3_ENTRIES) / len(mujoco.TASKS)
    vbppe_row = next(line for line in text.splitlines() if line.startswith("| vbppe |"))
    assert vbppe_row.split("|")[3].strip().startswith(f"{0.5 * share + 0.1 * (1 - share):.3f} ")  # the mean
    assert "| ars | 0.250 [0.250, 0.250]" in text
    assert "Not in the aggregate: ephe_rw (no runs of " in text


def test_mujoco_intervals_depend_on_their_scores_alone():
    """Each row's bootstrap is seeded on its own: the same scores give the same interval whatever came before."""
    pytest.importorskip("rliable")
    from benchmarks import mujoco

    scores = np.array([[1.0], [2.0], [4.0], [8.0], [16.0]])
    first = mujoco.interval_estimates(scores, 200)
    mujoco.interval_estimates(np.array([[0.0], [100.0], [5.0]]), 200)  # another row in between
    np.random.rand(17)
    assert mujoco.interval_estimates(scores, 200) == first
    (iqm, low, high), (mean, mean_low, mean_high) = first
    assert mean == pytest.approx(31.0 / 5) and low <= iqm <= high and mean_low <= mean <= mean_high
    assert iqm == pytest.approx((2.0 + 4.0 + 8.0) / 3)  # the middle half: scipy's trim_mean(x, 0.25) drops 1 of 5 each end


def test_mujoco_variants_are_their_entry_with_the_overrides():
    pytest.importorskip("rl_zoo3")
    from benchmarks import mujoco

    for task in mujoco.TASKS:
        for name, (algo, overrides) in mujoco.VARIANTS.items():
            base = mujoco.zoo_entry(algo, task)
            entry = mujoco.zoo_entry(name, task)
            overrides = dict(overrides)
            per_task = overrides.pop("per_task", {})  # task -> that task's own overrides
            expected = {**base, **overrides, **per_task.get(task, {}), "n_envs": entry["n_envs"]}
            assert algo in ("vbppe", "ephe_rw") and entry == expected and "per_task" not in entry
            if entry.get("common_random_numbers"):  # in process: one env per episode of an iteration, probes too
                probes = 4 if name == "vbppe_k1n" else 0
                assert entry["n_envs"] == entry["population_size"] * entry["n_eval_episodes"] + probes


def test_mujoco_probe_variant_is_the_package_option():
    """``vbppe_k1n`` (the retired prototype's setting) is the package's PooledNoise with probes: its envs and steps."""
    pytest.importorskip("mujoco")
    from benchmarks import mujoco
    from sb3_vbppe.vbppe import PooledNoise

    model, env = mujoco.build("vbppe_k1n", "Swimmer-v5", 0)
    assert model.reward_model == PooledNoise(probes=4, scale=0.03) and env.num_envs == model.population_size + 4
    model.learn(2 * 1000 * (model.population_size + 4))  # Swimmer: 1000-step episodes
    assert model.num_timesteps == 2 * 1000 * (model.population_size + 4)
    assert model.last_iteration.v_tilde[0] > 0


def test_mujoco_step_control_variants_build():
    pytest.importorskip("mujoco")
    from benchmarks import mujoco
    from sb3_vbppe.common.step_control import ClipUpStep, CumulativeStepSize

    for name, expected in [("vbppe_csa_d4", CumulativeStepSize(damping_factor=4.0)), ("ephe_rw_csa", CumulativeStepSize())]:
        model, _ = mujoco.build(name, "Hopper-v5", 0)
        assert model.step_control == expected
    assert mujoco.build("vbppe_clipup", "Swimmer-v5", 0)[0].step_control == ClipUpStep(max_speed=0.3)
    # the ARS-like settings and their ablation: each variant differs from vbppe_ars_clipup_s02 in its one part
    held = ClipUpStep(max_speed=0.02, scale_rate=0.0)
    assert mujoco.build("vbppe_ars_clipup", "Hopper-v5", 0)[0].step_control == ClipUpStep(max_speed=0.05, scale_rate=0.0)
    full = mujoco.build("vbppe_ars_clipup_s02", "Hopper-v5", 0)[0]
    assert full.step_control == held and full.mirrored_sampling and full.alive_bonus_offset == -1.0
    assert full.n_eval_episodes == 1 and full.search_distribution.scale.max().item() == mujoco.ARS_START_STD
    ablated = {name: mujoco.build(name, "Hopper-v5", 0)[0] for name in mujoco.VARIANTS if name.startswith("vbppe_ars_")}
    assert ablated["vbppe_ars_clipup_fit"].step_control == ClipUpStep(max_speed=0.02)
    assert ablated["vbppe_ars_eq6"].step_control is None
    assert ablated["vbppe_ars_clipup_wide"].search_distribution.scale.max().item() == 0.25
    assert ablated["vbppe_ars_clipup_no_offset"].alive_bonus_offset == 0.0
    assert not ablated["vbppe_ars_clipup_unmirrored"].mirrored_sampling
    # the per-task choice: the 0.02 variant's entry on Hopper and Walker2d, the 0.05 one's on the other three
    for task in mujoco.TASKS:
        same_as = "vbppe_ars_clipup" if task in mujoco.FAST_CLIPUP_TASKS else "vbppe_ars_clipup_s02"
        assert mujoco.zoo_entry("vbppe_ars_clipup_tuned", task) == mujoco.zoo_entry(same_as, task), task
    assert set(mujoco.FAST_CLIPUP_TASKS) == set(mujoco.TASKS) - {"Hopper-v5", "Walker2d-v5"}
    ephe = mujoco.build("ephe_rw_ars_clipup", "Hopper-v5", 0)[0]
    assert type(ephe).__name__ == "EPHERW" and ephe.step_control == held and ephe.mirrored_sampling


def test_thin_keeps_the_evaluation_rows_of_archived_curves(tmp_path):
    from benchmarks._runs import load_curves, pack, thin

    (tmp_path / "curves").mkdir()
    text = "iteration,timesteps,u_star\n1,10,\n2,20,-150.5\n3,30,\n4,40,-120.0\n"
    (tmp_path / "curves" / "v_seed0.csv").write_text(text)
    (tmp_path / "run.log").write_text("a log\n")
    pack(tmp_path)
    assert thin(tmp_path) == 1
    curve = load_curves(tmp_path)["v"][0]
    np.testing.assert_array_equal(curve["iteration"], [2, 4])
    np.testing.assert_array_equal(curve["u_star"], [-150.5, -120.0])
    import tarfile

    with tarfile.open(tmp_path / "runs.tar.xz") as archive:
        assert archive.extractfile("run.log").read() == b"a log\n"


def test_an_entrys_step_control_round_trips_through_the_search_space():
    """``benchmarks.tune`` writes an entry's step control as raw parameters that the sampler turns back into it."""
    from benchmarks.tune import _step_control_params
    from sb3_vbppe.common.step_control import ClipUpStep, CumulativeStepSize
    from sb3_vbppe.zoo.samplers import _step_control

    controls = [None, CumulativeStepSize(damping_factor=2.0, scale_rate=0.1), ClipUpStep(max_speed=0.05)]
    for control in [*controls, ClipUpStep(max_speed=0.05, scale_rate=0.0)]:
        raw = _step_control_params(control)
        assert _step_control(dict(raw)) == control, raw
    assert _step_control_params("ClipUpStep(max_speed=0.05, scale_rate=0.0)")["clipup_hold_width"] is True
    for outside in (ClipUpStep(max_speed=0.05, scale_rate=0.5), ClipUpStep(max_speed=0.05, momentum=0.5)):
        with pytest.raises(ValueError, match="not in the search space"):
            _step_control_params(outside)


def test_claim_keeps_a_run_to_one_process_and_takes_over_a_dead_ones(tmp_path):
    """Two runner processes on one folder: a live claim is respected, a dead process's claim on this host is not."""
    import os
    import socket
    import subprocess
    import sys

    from benchmarks._runs import claim

    path = tmp_path / "runs" / "a_Hopper-v5_seed0.csv"
    lock = path.with_name(path.name + ".claim")
    with claim(path) as mine:
        assert mine and lock.read_text() == f"{socket.gethostname()} {os.getpid()}"
        with claim(path) as again:  # held (by this live process)
            assert not again
    assert not lock.exists()  # released at the end
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    lock.write_text(f"{socket.gethostname()} {int(dead.stdout)}")  # a process killed mid-run
    with claim(path) as mine:
        assert mine
    lock.write_text(f"another-host-{socket.gethostname()} 1")  # another machine's claim is left to it
    with claim(path) as mine:
        assert not mine
    assert lock.exists()
    lock.unlink()
    with pytest.raises(RuntimeError), claim(path) as mine:  # a failed run releases its claim too
        raise RuntimeError("the run failed")
    assert not lock.exists()


def test_mujoco_run_one_skips_a_run_another_process_made_or_is_making(tmp_path, monkeypatch):
    """The runner's job list is made at its start; each run checks again before it starts."""
    from benchmarks import mujoco
    from benchmarks._runs import claim

    made = []
    monkeypatch.setattr(mujoco, "_run_one", lambda job: made.append(job[:3]) or "ran")
    job = ("ars", "Hopper-v5", 0, 1_000, 100, 1, tmp_path, 0, None)
    assert mujoco.run_one(job) == "ran" and made == [("ars", "Hopper-v5", 0)]
    row = [dict(timesteps=1_000, eval_return=1.0, eval_std=0.0, eval_mean_policy="", wall_seconds=1.0)]
    mujoco.write_rows(tmp_path / "runs" / "ars_Hopper-v5_seed0.csv", mujoco.COLUMNS, row)  # another process made it
    assert "skipped" in mujoco.run_one(job) and len(made) == 1
    other = ("ars", "Hopper-v5", 1, 1_000, 100, 1, tmp_path, 0, None)
    with claim(tmp_path / "runs" / "ars_Hopper-v5_seed1.csv"):  # being made by another (here: this) process
        assert "skipped" in mujoco.run_one(other)
    assert len(made) == 1 and mujoco.run_one(other) == "ran"
