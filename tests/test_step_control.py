"""
The step control (sb3_vbppe.common.step_control): its formulas against closed forms and simulation, and the option in
training (state saved, loaded, resumed and rolled back exactly; logged; bad input refused early).
"""

import math

import numpy as np
import pytest
import torch as th
from scipy import special
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.common.step_control import (
    ClipUpStep,
    CumulativeStepSize,
    StepInput,
    blended_scale,
    clipup_velocity,
    csa_constants,
    csa_log_factor,
    csa_path_update,
    csa_path_variance,
    expected_norm_of_standard_normal,
    parse_step_control,
    sample_std_factor,
    sep_cma_scale_rate,
)
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.vbppe import SampleMean
from tests._helpers import ITER, assert_same_state, assert_unchanged, make, search_state

CONTROLS = [
    CumulativeStepSize(),
    CumulativeStepSize(damping_factor=2.0),
    CumulativeStepSize(scale_rate=0.2),
    ClipUpStep(max_speed=0.5),
    ClipUpStep(max_speed=0.5, scale_rate=0.0),
]


def step_state(model) -> dict[str, th.Tensor]:
    return {
        f"{name}.{key}": value.clone()
        for name, module in model.step_control_state.items()
        for key, value in module.state_dict().items()
    }


# --- the formulas ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dim", [1, 2, 5, 36, 1841])
def test_expected_norm_is_the_chi_mean(dim):
    exact = math.sqrt(2.0) * math.exp(special.gammaln((dim + 1) / 2) - special.gammaln(dim / 2))
    assert expected_norm_of_standard_normal(dim) == pytest.approx(exact, rel=1e-3 if dim < 30 else 1e-4)  # an approximation


def test_csa_constants_are_hansens():
    # Hansen's tutorial, table 1, for n = 10 and the default weights' mu_eff of lambda = 10 (about 3.17)
    c_sigma, d_sigma = csa_constants(10, 3.1672)
    assert c_sigma == pytest.approx((3.1672 + 2) / (10 + 3.1672 + 5))
    assert d_sigma == pytest.approx(1 + c_sigma)  # sqrt((mu_eff - 1) / (n + 1)) < 1
    _, large = csa_constants(2, 100.0)
    assert large == pytest.approx(1 + 2 * (math.sqrt(99 / 3) - 1) + (102 / 107))


def test_the_sample_std_factor_is_the_student_t_std():
    assert sample_std_factor(math.inf) == 1.0
    draws = th.distributions.StudentT(7.0).sample((400_000,)).numpy()
    assert sample_std_factor(7.0) == pytest.approx(float(draws.std()), rel=0.02)
    with pytest.raises(ValueError, match="df > 2"):
        sample_std_factor(2.0)


def test_under_random_selection_the_path_stays_standard_and_the_width_does_not_drift():
    """Random weights and Gaussian draws: the corrected path length is about 1 from the start, so log sigma stays."""
    rng = np.random.default_rng(0)
    dim, n = 30, 12
    path, variance, total, lengths = np.zeros(dim), 0.0, 0.0, []
    for _ in range(400):
        z = rng.standard_normal((n, dim))
        w = rng.dirichlet(np.ones(n))
        mu_eff = 1.0 / np.sum(w**2)
        c_sigma, d_sigma = csa_constants(dim, mu_eff)
        path = csa_path_update(path, w @ z, c_sigma, mu_eff)
        variance = csa_path_variance(variance, c_sigma)
        total += csa_log_factor(float(np.linalg.norm(path)), dim, c_sigma, d_sigma, variance)
        lengths.append(np.linalg.norm(path) / math.sqrt(variance) / expected_norm_of_standard_normal(dim))
    assert np.mean(lengths[:20]) == pytest.approx(1.0, abs=0.1)  # no start-up transient
    assert np.mean(lengths) == pytest.approx(1.0, abs=0.05)
    assert abs(total) / 400 < 0.01  # per iteration


def test_consistent_steps_grow_the_width_and_cancelling_steps_shrink_it():
    control = CumulativeStepSize()
    control.bind(4, 8, math.inf)
    weights = np.full(8, 1 / 8)
    ones = np.ones(4)

    def step(direction):
        loc = np.zeros(4)
        return control.step(StepInput(loc, ones, math.inf, loc + direction, ones, weights))

    for _ in range(10):
        _, scale, diagnostics = step(0.5 * ones)
    assert np.all(scale > 1.0) and diagnostics["global_factor"] > 1.5 and diagnostics["path_length"] > 1.5
    control.bind(4, 8, math.inf)
    for i in range(10):
        _, scale, diagnostics = step((-1) ** i * 0.01 * ones)
    assert np.all(scale < 1.0) and diagnostics["global_factor"] < 0.9


def test_clipup_velocity_is_clipped_and_keeps_momentum():
    v = clipup_velocity(np.zeros(3), np.array([3.0, 4.0, 0.0]), step_size=0.5, momentum=0.9, max_speed=1.0)
    assert np.allclose(v, [0.3, 0.4, 0.0])
    v2 = clipup_velocity(v, np.array([3.0, 4.0, 0.0]), step_size=0.5, momentum=0.9, max_speed=1.0)
    assert np.linalg.norm(v2) == pytest.approx(0.95)
    v2 = clipup_velocity(v2, np.array([3.0, 4.0, 0.0]), step_size=0.5, momentum=0.9, max_speed=1.0)
    assert np.linalg.norm(v2) == pytest.approx(1.0) and np.allclose(v2 / np.linalg.norm(v2), [0.6, 0.8, 0.0])
    assert np.allclose(clipup_velocity(v, np.zeros(3), 0.5, 0.9, 1.0), 0.9 * v)  # no direction: momentum alone


def test_clipup_moves_by_its_velocity_and_keeps_eq6s_scale():
    control = ClipUpStep(max_speed=1.0)
    control.bind(2, 4, math.inf)
    loc, scale = np.zeros(2), np.ones(2)
    new_loc, new_scale, diagnostics = control.step(
        StepInput(loc, scale, 25.0, np.array([10.0, 0.0]), 0.5 * scale, np.full(4, 0.25))
    )
    assert np.allclose(new_loc, [0.5, 0.0]) and np.allclose(new_scale, 0.5) and diagnostics["speed"] == pytest.approx(0.5)


def test_the_scale_rate_moves_the_variance_that_fraction_of_the_way():
    old, new = np.array([1.0, 2.0, 0.5]), np.array([0.5, 2.0, 1.5])
    assert np.allclose(blended_scale(old, new, 0.25) ** 2, 0.75 * old**2 + 0.25 * new**2)
    assert np.array_equal(blended_scale(old, new, 1.0), new)
    # In a step: eq. (6)'s location, the blended scale times CSA's factor (the same factor as at scale_rate 1)
    rng = np.random.default_rng(0)
    update = StepInput(np.zeros(3), old, math.inf, 0.3 * rng.standard_normal(3), new, np.full(8, 1 / 8))
    full, slow = CumulativeStepSize(), CumulativeStepSize(scale_rate=0.25)
    for control in (full, slow):
        control.bind(3, 8, math.inf)
    loc_full, scale_full, _ = full.step(update)
    loc_slow, scale_slow, _ = slow.step(update)
    assert np.array_equal(loc_full, loc_slow) and np.allclose(scale_slow / scale_full, blended_scale(old, new, 0.25) / new)


def test_clipup_scale_rate_holds_or_blends_the_width_and_leaves_the_step():
    old, new = np.array([1.0, 2.0, 0.5]), np.array([0.5, 2.0, 1.5])
    update = StepInput(np.zeros(3), old, math.inf, np.array([0.3, -0.1, 0.2]), new, np.full(8, 1 / 8))
    results = {}
    for rate in (1.0, 0.25, 0.0):
        control = ClipUpStep(max_speed=0.1, scale_rate=rate)
        control.bind(3, 8, math.inf)
        results[rate] = control.step(update)
    assert np.array_equal(results[1.0][1], new) and np.array_equal(results[0.0][1], old)
    assert np.allclose(results[0.25][1] ** 2, 0.75 * old**2 + 0.25 * new**2)
    for rate in (0.25, 0.0):  # the location's step does not depend on the width's rate
        assert np.array_equal(results[rate][0], results[1.0][0])
    # the step: step_size (max_speed / 2) along eq. (6)'s direction
    assert np.allclose(results[0.0][0], 0.05 * update.new_loc / np.linalg.norm(update.new_loc))


def test_a_held_width_stays_at_init_std_in_training():
    model = make(
        VBPPE,
        population_size=8,
        n_eval_episodes=1,
        reward_model=SampleMean(),
        init_std=0.3,
        seed=2,
        step_control=ClipUpStep(max_speed=0.2, scale_rate=0.0),
    )
    loc_before = search_state(model)
    model.learn(3 * 8 * 200)
    scale = model.search_distribution.scale
    assert th.allclose(scale, th.full_like(scale, 0.3)), "scale_rate=0 holds the width"
    assert not all(th.equal(loc_before[key], value) for key, value in search_state(model).items())


def test_sep_cma_scale_rate_against_the_closed_form_and_pycma():
    # (D + 2) / 3 * 2 (mu - 2 + 1 / mu) / ((D + 2)**2 + mu) at D = 36, mu = 8
    assert sep_cma_scale_rate(36, 8.0) == pytest.approx(38 / 3 * 2 * 6.125 / (38**2 + 8))
    assert sep_cma_scale_rate(1, 1.0) <= 1.0
    cma = pytest.importorskip("cma")
    for dim, popsize in ((36, 16), (108, 16), (1841, 26)):
        es = cma.CMAEvolutionStrategy(np.zeros(dim), 0.1, {"CMA_diagonal": True, "popsize": popsize, "verbose": -9})
        # pycma's constants are its own refinement of the paper's (an offset in the rank-mu rate, another scaling in
        # large D): 1% of its cmu_sep at D = 36, within 1.5x of it up to D = 1841
        ratio = sep_cma_scale_rate(dim, es.sp.weights.mueff) / es.sp.cmu_sep
        assert 1 / 1.5 < ratio < 1.5 and (dim != 36 or ratio == pytest.approx(1.0, rel=0.01)), (dim, ratio)


@pytest.mark.parametrize("control", [*CONTROLS, ClipUpStep(max_speed=1.0, step_size=0.2, momentum=0.5)])
def test_the_spelling_round_trips(control):
    assert parse_step_control(repr(control)) == control


@pytest.mark.parametrize(
    ("make_control", "match"),
    [
        (lambda: CumulativeStepSize(damping_factor=-1.0), "damping_factor"),
        (lambda: CumulativeStepSize(damping_factor=0.0), "damping_factor"),
        (lambda: CumulativeStepSize(scale_rate=0.0), "scale_rate"),
        (lambda: CumulativeStepSize(scale_rate=1.5), "scale_rate"),
        (lambda: CumulativeStepSize(scale_rate=float("nan")), "scale_rate"),
        (lambda: ClipUpStep(max_speed=-0.1), "max_speed"),
        (lambda: ClipUpStep(max_speed=1.0, step_size=0.0), "step_size"),
        (lambda: ClipUpStep(max_speed=1.0, momentum=1.0), "momentum"),
        (lambda: ClipUpStep(max_speed=1.0, scale_rate=-0.1), "scale_rate"),
        (lambda: ClipUpStep(max_speed=1.0, scale_rate=2.0), "scale_rate"),
        (lambda: parse_step_control("Adam()"), "ClipUpStep.*CumulativeStepSize"),
        (lambda: parse_step_control("CumulativeStepSize(damping_factor=x)"), "literal"),
        (lambda: parse_step_control("__import__('os')"), "literal"),
    ],
)
def test_bad_step_controls_are_refused_naming_the_argument(make_control, match):
    with pytest.raises(ValueError, match=match):
        make_control()


def test_bad_step_control_arguments_of_the_algorithm():
    with pytest.raises(TypeError, match="step_control must be"):
        make(VBPPE, step_control=3)
    with pytest.raises(ValueError, match="not the spelling of one of"):
        make(VBPPE, step_control="csa")
    # Eq. (6) gives df = 2 alpha0 + J = J - 1 with the paper's prior: J = 3 has an infinite variance.
    with pytest.raises(ValueError, match="df > 2"):
        make(VBPPE, population_size=3, step_control=CumulativeStepSize())


# --- in training ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
@pytest.mark.parametrize("control", CONTROLS, ids=repr)
def test_it_trains_logs_and_changes_only_what_it_should(algo, control, tmp_path):
    model = make(algo, step_control=control)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    plain = make(algo)
    model.learn(3 * ITER)
    plain.learn(3 * ITER)
    assert model.n_iterations == 3
    diagnostics = model.last_iteration.step_diagnostics
    assert "step_norm" in diagnostics and all(math.isfinite(v) for v in diagnostics.values())
    header = (tmp_path / "progress.csv").read_text().splitlines()[0]
    assert "train/step_control/step_norm" in header
    # The first iteration's candidates are the same draws; the update after it is not.
    assert np.array_equal(model.last_iteration.theta.shape, plain.last_iteration.theta.shape)
    assert not th.equal(model.search_distribution.loc, plain.search_distribution.loc)


def test_without_a_step_control_nothing_is_logged_or_saved(tmp_path):
    model = make(VBPPE).learn(ITER)
    assert model.last_iteration.step_diagnostics == {}
    assert "step_control_state" not in model._get_torch_save_params()[0]


@pytest.mark.parametrize("control", CONTROLS, ids=repr)
def test_the_state_is_saved_loaded_and_resumed_exactly(control, tmp_path):
    reference = make(VBPPE, step_control=control).learn(4 * ITER)
    first = make(VBPPE, step_control=type(control)(**control._arguments())).learn(2 * ITER)
    first.save(tmp_path / "half")
    resumed = VBPPE.load(tmp_path / "half", env=first.get_env())
    assert resumed.step_control == control
    assert step_state(resumed).keys() == step_state(first).keys()
    for key, value in step_state(first).items():
        assert th.equal(value, step_state(resumed)[key]), key
    resumed.learn(2 * ITER, reset_num_timesteps=False)
    assert_same_state(reference, resumed)
    for key, value in step_state(reference).items():
        assert th.equal(value, step_state(resumed)[key]), key


class StopMidIteration(BaseCallback):
    def __init__(self, at_step: int) -> None:
        super().__init__()
        self.at_step = at_step

    def _on_step(self) -> bool:
        return self.n_calls != self.at_step


def test_a_stopped_iteration_leaves_the_state_as_it_was():
    model = make(VBPPE, step_control=CumulativeStepSize()).learn(2 * ITER)
    before, before_step = search_state(model), step_state(model)
    model.learn(ITER, callback=StopMidIteration(50), reset_num_timesteps=False)
    assert model.n_iterations == 2
    assert_unchanged(before, model)
    for key, value in before_step.items():
        assert th.equal(value, step_state(model)[key]), key


def test_a_non_finite_step_is_a_clear_error_with_the_model_kept(tmp_path):
    calls = {"n": 0}

    class BreaksSecond(CumulativeStepSize):
        def step(self, update):
            loc, scale, diagnostics = super().step(update)
            calls["n"] += 1
            return (loc * np.nan if calls["n"] == 2 else loc), scale, diagnostics

    model = make(VBPPE, step_control=BreaksSecond()).learn(ITER)
    before, before_step = search_state(model), step_state(model)
    with pytest.raises(ValueError, match=r"non-finite location.*left as after iteration 1"):
        model.learn(ITER, reset_num_timesteps=False)
    assert model.n_iterations == 1
    assert_unchanged(before, model)
    for key, value in before_step.items():
        assert th.equal(value, step_state(model)[key]), key
    model.save(tmp_path / "kept")
    assert VBPPE.load(tmp_path / "kept").n_iterations == 1


def test_the_spelling_works_as_an_argument_and_on_the_vectorised_pendulum():
    model = VBPPE(
        "MlpPolicy",
        make_vec_pendulum(8),
        population_size=8,
        n_eval_episodes=1,
        reward_model=SampleMean(),
        step_control="CumulativeStepSize()",
        seed=1,
    )
    assert model.step_control == CumulativeStepSize()
    model.learn(3 * 8 * 200)
    assert model.last_iteration.step_diagnostics["path_length"] > 0


@pytest.mark.parametrize(
    ("control", "spelling"),
    [
        (CumulativeStepSize(damping_factor=2.0), "CumulativeStepSize(damping_factor=2.0)"),
        (ClipUpStep(max_speed=0.5), "ClipUpStep(max_speed=0.5)"),
    ],
)
def test_an_object_pickled_before_scale_rate_existed_loads_as_rate_one(control, spelling):
    """A file of an older release pickles the object's ``__dict__`` without ``scale_rate``: it acts as rate 1."""
    import pickle

    expected = parse_step_control(spelling)
    del control.__dict__["scale_rate"]  # the attributes an older object had
    loaded = pickle.loads(pickle.dumps(control))
    assert loaded.scale_rate == 1.0 and loaded == expected and repr(loaded) == spelling
