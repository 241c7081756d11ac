"""
Step control: the search distribution's location step and width set apart from eq. (6)'s refit (an opt-in; a
departure from the paper, whose defaults stay bit for bit).

Eq. (6) moves the location to the weighted mean of the candidates and refits the scale to their weighted spread
around it, so each step is a fraction of the distribution's width, and the width shrinks by the selection every
iteration (by about ``1 - 1 / ESS`` in variance even when the weights carry no signal). On MuJoCo the search narrows
before the returns say where to go (``benchmarks/results/mujoco_issue23.md``). The methods that do well there control
the step or the width apart from the weights' concentration:

* :class:`CumulativeStepSize`: CMA-ES's cumulative step-size adaptation (CSA; Hansen 2016, "The CMA Evolution
  Strategy: A Tutorial", eqs. 43-44, in its diagonal form of sep-CMA-ES, Ros & Hansen 2008). An evolution path
  accumulates the whitened location steps; when successive steps point the same way the path is longer than under
  random selection and eq. (6)'s scale is multiplied by a factor above 1, when they cancel by a factor below 1.
* :class:`ClipUpStep`: a search-gradient step of bounded speed (ClipUp, Toklu et al. 2020): the VBPPE weights shape
  the fitness, their eq. (6) step gives the direction, and a velocity with momentum, clipped to ``max_speed``, moves
  the location by an amount in parameter units that does not depend on the width. Eq. (6) still sets the scale.

The seam (:class:`StepControl`) acts once per iteration, after eq. (6): ``(the distribution before, the one eq. (6)
gives, the weights, its own state) -> (location, scale)``. The temperature solve and ``log_prob`` are unchanged. Its
state (the path, the velocity) is a torch module, saved, loaded and rolled back with the search state. The pure
functions below carry the formulas.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_vbppe.common.spelling import Spelled, parse_spelling
from sb3_vbppe.common.validation import check_int, check_real

# --- the formulas ---------------------------------------------------------------------------------------------------


def expected_norm_of_standard_normal(dim: int) -> float:
    """``E || N(0, I_D) ||``, by Hansen's approximation ``sqrt(D) (1 - 1/(4D) + 1/(21 D**2))`` (tutorial, p. 28)."""
    n = float(check_int("dim", dim, low=1))
    return math.sqrt(n) * (1.0 - 1.0 / (4.0 * n) + 1.0 / (21.0 * n * n))


def csa_constants(dim: int, mu_eff: float) -> tuple[float, float]:
    """
    CSA's learning rate of the path and damping (Hansen 2016, table 1; sep-CMA-ES uses the same):

    ``c_sigma = (mu_eff + 2) / (D + mu_eff + 5)`` and ``d_sigma = 1 + 2 max(0, sqrt((mu_eff - 1) / (D + 1)) - 1) +
    c_sigma``.

    :param dim: ``D``
    :param mu_eff: the variance-effective selection mass ``1 / sum w_tilde**2`` (VBPPE's ESS), >= 1
    """
    n = float(check_int("dim", dim, low=1))
    mu = check_real("mu_eff", mu_eff, low=1.0)
    c_sigma = (mu + 2.0) / (n + mu + 5.0)
    d_sigma = 1.0 + 2.0 * max(0.0, math.sqrt((mu - 1.0) / (n + 1.0)) - 1.0) + c_sigma
    return c_sigma, d_sigma


def sample_std_factor(df: float) -> float:
    """
    The standard deviation of a standard draw of the search distribution: ``sqrt(df / (df - 2))`` for a Student-t
    with ``df > 2``, 1 for the Gaussian (``df = inf``). A whitened step divided by it has unit variance under random
    selection, as CSA's reference ``N(0, I)`` assumes.

    :raises ValueError: for ``df <= 2`` (infinite variance: CSA has no reference length)
    """
    if math.isinf(df):
        return 1.0
    if not df > 2.0:
        raise ValueError(
            f"cumulative step-size adaptation needs a search distribution of finite variance (df > 2), got df={df}: "
            "use a larger population_size (eq. 6 gives df = 2 alpha0 + population_size)"
        )
    return math.sqrt(df / (df - 2.0))


def csa_path_update(path: np.ndarray, whitened_step: np.ndarray, c_sigma: float, mu_eff: float) -> np.ndarray:
    """
    Hansen 2016, eq. (43) in diagonal form: ``p <- (1 - c_sigma) p + sqrt(c_sigma (2 - c_sigma) mu_eff) y`` with ``y``
    the location step over the sampling scale (``(m' - m) / (sigma sqrt(diag C))``; here divided by the sampling
    scale and :func:`sample_std_factor`). Under random selection ``sqrt(mu_eff) y ~ N(0, I)`` and the path stays
    ``N(0, I)`` distributed.
    """
    return (1.0 - c_sigma) * path + math.sqrt(c_sigma * (2.0 - c_sigma) * mu_eff) * whitened_step


def csa_path_variance(variance: float, c_sigma: float) -> float:
    """
    The variance of each coordinate of a path started at 0 under random selection, after one more update:
    ``v <- (1 - c_sigma)**2 v + c_sigma (2 - c_sigma)``, from 0 towards 1. Dividing ``||p||`` by ``sqrt(v)`` takes out
    the start-up transient, in which a path of ``t`` updates is shorter than ``E||N(0, I)||`` by
    ``sqrt(1 - (1 - c_sigma)**(2 t))`` and plain CSA would shrink the width for about ``1 / c_sigma`` iterations.
    """
    return (1.0 - c_sigma) ** 2 * variance + c_sigma * (2.0 - c_sigma)


def csa_log_factor(path_norm: float, dim: int, c_sigma: float, d_sigma: float, path_variance: float = 1.0) -> float:
    """
    Hansen 2016, eq. (44): ``log(sigma' / sigma) = (c_sigma / d_sigma) (||p|| / E||N(0, I)|| - 1)``, with ``||p||``
    divided by ``sqrt(path_variance)`` (:func:`csa_path_variance`; 1: the stationary path).
    """
    return (c_sigma / d_sigma) * (path_norm / math.sqrt(path_variance) / expected_norm_of_standard_normal(dim) - 1.0)


def blended_scale(old_scale: np.ndarray, new_scale: np.ndarray, rate: float) -> np.ndarray:
    """
    The scale whose variance is ``rate`` of the way from ``old_scale``'s to ``new_scale``'s:
    ``sqrt((1 - rate) old**2 + rate new**2)`` (sep-CMA-ES's rank-mu update of a diagonal covariance, Ros & Hansen
    2008, with eq. (6)'s weighted spread as the rank-mu term).
    """
    return np.sqrt((1.0 - rate) * old_scale**2 + rate * new_scale**2)


def sep_cma_scale_rate(dim: int, mu_eff: float) -> float:
    """
    sep-CMA-ES's learning rate of the diagonal covariance (Ros & Hansen 2008): ``(D + 2) / 3`` times CMA-ES's rank-mu
    rate ``2 (mu_eff - 2 + 1 / mu_eff) / ((D + 2)**2 + mu_eff)`` (Hansen 2016, table 1, ``alpha_mu = 2``), at most 1;
    a value for :class:`CumulativeStepSize`'s ``scale_rate``.
    """
    n = float(check_int("dim", dim, low=1))
    mu = check_real("mu_eff", mu_eff, low=1.0)
    c_mu = 2.0 * (mu - 2.0 + 1.0 / mu) / ((n + 2.0) ** 2 + mu)
    return float(min(1.0, max(0.0, (n + 2.0) / 3.0 * c_mu)))


def clipup_velocity(
    velocity: np.ndarray, direction: np.ndarray, step_size: float, momentum: float, max_speed: float
) -> np.ndarray:
    """
    ClipUp (Toklu et al. 2020, algorithm 1): ``v <- momentum v + step_size g / ||g||``, then ``v`` clipped to norm
    ``max_speed``. ``g = 0`` (no direction) adds nothing.
    """
    norm = float(np.linalg.norm(direction))
    velocity = momentum * velocity + (step_size * direction / norm if norm > 0.0 else 0.0)
    speed = float(np.linalg.norm(velocity))
    return velocity * (max_speed / speed) if speed > max_speed else velocity


# --- the seam -------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StepInput:
    """One iteration's update, as the step control gets it (float64 arrays)."""

    #: location and scale ``(D,)`` of the distribution the candidates were drawn from
    old_loc: np.ndarray
    old_scale: np.ndarray
    #: its degrees of freedom (``inf``: Gaussian)
    old_df: float
    #: location and scale ``(D,)`` eq. (6) (or EPHE-RW's maximum likelihood) gives
    new_loc: np.ndarray
    new_scale: np.ndarray
    #: the normalised weights ``w_tilde`` of the samples the update used (reused ones included), summing to 1
    weights: np.ndarray


class StepControl(Spelled, ABC):
    """
    What happens after eq. (6) (see the module docstring). Constructor arguments are the configuration (pickled with
    the saved model); :meth:`bind` builds the state, a torch module (:meth:`state_modules`), saved with the model's
    state dicts. ``repr`` gives the spelling that constructs it.
    """

    #: ``D``, once bound
    n_params: int | None = None
    #: the state (built by :meth:`bind`)
    state: VectorState | None = None
    #: the fraction of eq. (6)'s change of the variance taken each iteration (:meth:`width`); a class default, so
    #: that an object pickled before ``scale_rate`` existed (a file saved by 0.3.x) loads as 1, eq. (6)'s own width
    scale_rate: float = 1.0
    _bound_attributes = ("n_params",)

    def bind(self, n_params: int, population_size: int, min_df: float) -> None:
        """
        Check this step control against the algorithm's settings and build its state (empty).

        :param n_params: ``D``
        :param population_size: ``J``
        :param min_df: the smallest degrees of freedom the search distribution takes after an update (``inf``: Gaussian)
        :raises ValueError: if it does not work with these settings
        """
        self.n_params = n_params

    def width(self, update: StepInput) -> np.ndarray:
        """
        The scale after this iteration, before any factor of the subclass: eq. (6)'s own when ``scale_rate`` is 1,
        else :func:`blended_scale` of the old and eq. (6)'s, ``scale_rate`` of the way in variance (0: the old held).
        """
        if self.scale_rate == 1.0:
            return update.new_scale
        return blended_scale(update.old_scale, update.new_scale, self.scale_rate)

    @abstractmethod
    def step(self, update: StepInput) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
        """The new location and scale ``(D,)`` and what to log (``train/step_control/<key>``); updates the state."""


class VectorState(nn.Module):
    """
    A float64 vector ``(D,)`` and two float64 scalars as module buffers: a path or velocity, a running total (the
    log of CSA's global factor, ClipUp's distance travelled) and CSA's path variance.
    """

    vector: th.Tensor
    total: th.Tensor
    variance: th.Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("vector", th.zeros(dim, dtype=th.float64))
        self.register_buffer("total", th.zeros((), dtype=th.float64))
        self.register_buffer("variance", th.zeros((), dtype=th.float64))


class CumulativeStepSize(StepControl):
    """
    CSA after eq. (6) (Hansen 2016, eqs. 43-44; sep-CMA-ES's diagonal whitening): each iteration the path
    ``p`` takes the location step ``y = (loc' - loc) / (scale * s_t)`` (``s_t`` of :func:`sample_std_factor`), and eq.
    (6)'s scale is multiplied by ``exp((c_sigma / d) (||p|| / E||N(0, I)|| - 1))``, ``d = damping_factor * d_sigma``. Under
    random selection the factor is 1 on average and eq. (6) alone sets the width; when successive steps point the
    same way the width grows, and with it the next step. ``mu_eff`` is the ESS of the weights, so the constants
    follow the temperature solve's selection.

    The path starts at 0; its length is taken relative to what a path of as many updates has under random selection
    (:func:`csa_path_variance`), so the first ``1 / c_sigma`` iterations do not shrink the width for being few.

    Logged: ``global_factor`` (the product of the factors so far: the width relative to eq. (6)'s own),
    ``path_length`` (``||p||`` over its expectation under random selection, about 1 then) and ``step_norm``
    (``||loc' - loc||``).

    ``scale_rate`` below 1 also keeps eq. (6) from refitting the width in full each iteration: the variance moves by
    that fraction towards eq. (6)'s, ``scale**2 <- (1 - c) old_scale**2 + c new_scale**2`` (before CSA's factor), as
    sep-CMA-ES's diagonal covariance moves with its rank-mu learning rate (:func:`sep_cma_scale_rate`, about 0.1 for a
    linear Hopper policy) instead of being re-estimated from one iteration's weighted samples.

    :param damping_factor: > 0, multiplies ``d_sigma`` (1: Hansen's; larger: slower changes of the width)
    :param scale_rate: in (0, 1], the fraction of eq. (6)'s change of the variance taken each iteration (1: all of
        it, eq. 6's own width)
    """

    def __init__(self, damping_factor: float = 1.0, scale_rate: float = 1.0) -> None:
        self.damping_factor = check_real("damping_factor", damping_factor, low=0.0, low_inclusive=False)
        self.scale_rate = check_real("scale_rate", scale_rate, 0.0, 1.0, low_inclusive=False)
        self.state: VectorState | None = None

    def bind(self, n_params: int, population_size: int, min_df: float) -> None:
        sample_std_factor(min_df)  # a distribution of infinite variance is refused here, not in the first update
        super().bind(n_params, population_size, min_df)
        self.state = VectorState(n_params)

    def state_modules(self) -> dict[str, nn.Module]:
        return {} if self.state is None else {"state": self.state}

    def _arguments(self) -> dict[str, Any]:
        arguments: dict[str, Any] = {} if self.damping_factor == 1.0 else {"damping_factor": self.damping_factor}
        if self.scale_rate != 1.0:
            arguments["scale_rate"] = self.scale_rate
        return arguments

    def step(self, update: StepInput) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
        assert self.state is not None, "bind() first"
        weights = np.asarray(update.weights, dtype=np.float64)
        mu_eff = 1.0 / float(np.sum(weights**2))
        dim = update.old_loc.shape[0]
        c_sigma, d_sigma = csa_constants(dim, mu_eff)
        whitened = (update.new_loc - update.old_loc) / (update.old_scale * sample_std_factor(update.old_df))
        path = csa_path_update(self.state.vector.numpy(), whitened, c_sigma, mu_eff)
        variance = csa_path_variance(float(self.state.variance), c_sigma)
        path_norm = float(np.linalg.norm(path))
        log_factor = csa_log_factor(path_norm, dim, c_sigma, d_sigma * self.damping_factor, variance)
        self.state.vector.copy_(th.as_tensor(path))
        self.state.variance.fill_(variance)
        self.state.total.add_(log_factor)
        diagnostics = {
            "global_factor": float(np.exp(float(self.state.total))),  # inf (no error) if it ever overflows
            "path_length": path_norm / math.sqrt(variance) / expected_norm_of_standard_normal(dim),
            "step_norm": float(np.linalg.norm(update.new_loc - update.old_loc)),
        }
        return update.new_loc, self.width(update) * math.exp(log_factor), diagnostics


class ClipUpStep(StepControl):
    """
    A location step of bounded speed (ClipUp, Toklu et al. 2020): the direction is eq. (6)'s own step
    ``g = loc' - loc = sum w_tilde (theta - loc)`` (the VBPPE weights as the fitness shaping), the velocity
    ``v <- momentum v + step_size g / ||g||`` is clipped to ``max_speed``, and the location moves by ``v``. The step's
    size is set in parameter units, apart from the width; eq. (6) still sets the scale.

    Logged: ``speed`` (``||v||``), ``step_norm`` (the same: the location's move) and ``eq6_step_norm`` (``||g||``).

    ``scale_rate`` below 1 moves the width only that fraction of the way to eq. (6)'s (in variance, as
    :class:`CumulativeStepSize`'s); 0 holds it at ``init_std``, so that the search is ARS's or PGPE's with a fixed
    perturbation width: a step in parameter units over a width that the selection does not change.

    :param max_speed: > 0, the largest step (Toklu et al.: the main hyperparameter)
    :param step_size: > 0, the speed added per iteration; ``None``: ``max_speed / 2`` (their recommendation)
    :param momentum: in ``[0, 1)``, 0.9 by default (theirs)
    :param scale_rate: in ``[0, 1]``, the fraction of eq. (6)'s change of the variance taken each iteration (1: eq.
        (6)'s own width; 0: the width held)
    """

    def __init__(
        self, max_speed: float, step_size: float | None = None, momentum: float = 0.9, scale_rate: float = 1.0
    ) -> None:
        self.max_speed = check_real("max_speed", max_speed, low=0.0, low_inclusive=False)
        self.step_size = (
            0.5 * self.max_speed if step_size is None else check_real("step_size", step_size, low=0.0, low_inclusive=False)
        )
        self.momentum = check_real("momentum", momentum, 0.0, 1.0, high_inclusive=False)
        self.scale_rate = check_real("scale_rate", scale_rate, 0.0, 1.0)
        self._default_step_size = step_size is None
        self.state: VectorState | None = None

    def bind(self, n_params: int, population_size: int, min_df: float) -> None:
        super().bind(n_params, population_size, min_df)
        self.state = VectorState(n_params)

    def state_modules(self) -> dict[str, nn.Module]:
        return {} if self.state is None else {"state": self.state}

    def _arguments(self) -> dict[str, Any]:
        arguments: dict[str, Any] = {"max_speed": self.max_speed}
        if not self._default_step_size:
            arguments["step_size"] = self.step_size
        if self.momentum != 0.9:
            arguments["momentum"] = self.momentum
        if self.scale_rate != 1.0:
            arguments["scale_rate"] = self.scale_rate
        return arguments

    def step(self, update: StepInput) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
        assert self.state is not None, "bind() first"
        direction = update.new_loc - update.old_loc
        velocity = clipup_velocity(self.state.vector.numpy(), direction, self.step_size, self.momentum, self.max_speed)
        self.state.vector.copy_(th.as_tensor(velocity))
        speed = float(np.linalg.norm(velocity))
        self.state.total.add_(speed)
        diagnostics = {"speed": speed, "step_norm": speed, "eq6_step_norm": float(np.linalg.norm(direction))}
        return update.old_loc + velocity, self.width(update), diagnostics


#: The step controls by class name, for :func:`parse_step_control`
STEP_CONTROLS: dict[str, type[StepControl]] = {cls.__name__: cls for cls in (CumulativeStepSize, ClipUpStep)}


def parse_step_control(text: str) -> StepControl:
    """
    A step control from its ``repr`` (e.g. ``"CumulativeStepSize()"``, as a hyperparameter file writes it): only the
    classes of :data:`STEP_CONTROLS` with literal keyword arguments; nothing is evaluated.

    :raises ValueError: if ``text`` is not such a call
    """
    return parse_spelling(text, STEP_CONTROLS, "step_control", "CumulativeStepSize()")
