"""
Diagonal search distributions over the flattened policy parameters ``theta`` (shape ``(D,)``).

* :class:`DiagonalStudentT`: VBPPE's sampling distribution, updated by eq. (6).
* :class:`DiagonalGaussian`: EPHE-RW's sampling distribution, updated by weighted maximum likelihood.

Both are ``torch.nn.Module`` s whose whole state lives in registered float64 buffers, so a module's ``state_dict``
(and hence SB3's save/load) carries it exactly. Sampling takes an explicit ``torch.Generator`` and never touches
global random state.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np
import torch as th
from torch import nn

from sb3_vbppe.common.normal_gamma import (
    Eq6Scale,
    NormalGammaPrior,
    weighted_gaussian_mle,
    weighted_parameter_posterior,
)
from sb3_vbppe.common.validation import check_int, check_real

#: Fraction of points of the square [-1, 1]^2 inside the unit disc (pi / 4): the acceptance rate of Bailey's polar
#: method, used to size the batch of proposals.
_POLAR_ACCEPTANCE = math.pi / 4.0
#: Extra proposals drawn on top of the expected need, so that one round almost always suffices.
_POLAR_OVERDRAW = 1.1


#: Numerical floor of a Gaussian's standard deviation, applied only where the weighted maximum-likelihood std is
#: (nearly) 0: the square root of the smallest normal float64, so that the variance is still a normal number.
SMALLEST_STD = math.sqrt(float(np.finfo(np.float64).tiny))


def student_t_entropy_per_param(df: float, scale: np.ndarray) -> float:
    """
    Mean differential entropy (nats) per coordinate of a diagonal Student-t with common ``df`` and per-coordinate
    ``scale``: ``(1/D) sum_d [log s_d + (nu+1)/2 (psi((nu+1)/2) - psi(nu/2)) + log(sqrt(nu) B(nu/2, 1/2))]``.

    :param df: degrees of freedom ``nu`` > 0; ``math.inf`` gives the Gaussian limit
    :param scale: scales ``s_d`` > 0, shape ``(D,)``
    """
    nu = float(df)
    if not nu > 0.0:
        raise ValueError(f"df must be > 0, got {df}")
    if math.isinf(nu):
        return gaussian_entropy_per_param(scale)
    scale = np.asarray(scale, dtype=np.float64)
    if scale.size == 0 or not np.all(scale > 0.0) or not np.all(np.isfinite(scale)):
        raise ValueError("scale must be a non-empty array of finite values > 0")
    half = th.tensor([0.5 * (nu + 1.0), 0.5 * nu], dtype=th.float64)
    psi = th.special.digamma(half)
    log_beta = math.lgamma(0.5 * nu) + math.lgamma(0.5) - math.lgamma(0.5 * (nu + 1.0))
    constant = 0.5 * (nu + 1.0) * float(psi[0] - psi[1]) + 0.5 * math.log(nu) + log_beta
    return float(np.mean(np.log(scale))) + constant


def gaussian_entropy_per_param(std: np.ndarray) -> float:
    """
    Mean differential entropy (nats) per coordinate of a diagonal Gaussian: ``(1/D) sum_d 1/2 log(2 pi e sigma_d**2)``.
    ``N(0, 1)`` gives ``1.4189...``.

    :param std: standard deviations ``sigma_d`` > 0, shape ``(D,)``
    """
    std = np.asarray(std, dtype=np.float64)
    if std.size == 0 or not np.all(std > 0.0) or not np.all(np.isfinite(std)):
        raise ValueError("std must be a non-empty array of finite values > 0")
    return 0.5 * math.log(2.0 * math.pi * math.e) + float(np.mean(np.log(std)))


def sample_standard_t(df: float, shape: tuple[int, ...], generator: th.Generator | None = None) -> th.Tensor:
    """
    Standard Student-t samples (float64) by Bailey's polar method (Bailey 1994, Math. Comp. 62(206)), which is exact
    for any real ``df > 0`` and needs only uniforms, so it runs on an explicit ``torch.Generator``: draw ``U, V``
    uniform on ``(-1, 1)``, keep pairs with ``W = U**2 + V**2 <= 1`` (probability pi/4) and return
    ``U sqrt(df (W**(-2/df) - 1) / W)``.

    :param df: degrees of freedom > 0
    :param shape: output shape
    :param generator: the random generator (``None``: torch's default generator)
    """
    n_needed = math.prod(shape)
    accepted: list[th.Tensor] = []
    n_have = 0
    while n_have < n_needed:
        n_proposals = int((n_needed - n_have) / _POLAR_ACCEPTANCE * _POLAR_OVERDRAW) + 16
        uv = th.rand((2, n_proposals), generator=generator, dtype=th.float64)
        uv.mul_(2.0).sub_(1.0)
        # The same IEEE operations as ``w = u*u + v*v; u * sqrt(df * (w**(-2/df) - 1) / w)`` on the kept pairs, in
        # place, with numpy's (much faster) selection; the power stays torch's.
        u, v = uv.numpy()
        w = u * u
        w += v * v
        kept = np.flatnonzero((w <= 1.0) & (w > 0.0))
        u_kept, w_kept = th.from_numpy(u.take(kept)), th.from_numpy(w.take(kept))
        t = th.pow(w_kept, -2.0 / df)
        t.sub_(1.0).mul_(df).div_(w_kept).sqrt_().mul_(u_kept)
        accepted.append(t)
        n_have += int(t.shape[0])
    if not accepted:
        return th.empty(shape, dtype=th.float64)
    return th.cat(accepted)[:n_needed].reshape(shape)


class SearchDistribution(nn.Module, ABC):
    """
    A diagonal distribution over flat parameter vectors of dimension ``D``. Subclasses keep their state in float64
    buffers.
    """

    @property
    def dim(self) -> int:
        """Number of parameters ``D``."""
        return int(self.mean.shape[0])

    #: Name of the float64 buffer holding the per-coordinate scale (``"scale"`` or ``"std"``); the location is ``loc``.
    _scale_name: ClassVar[str]
    loc: th.Tensor

    @property
    def mean(self) -> th.Tensor:
        """The location ``(D,)``: the mean where it exists (Student-t: ``df > 1``), and the centre of symmetry."""
        return self.loc

    @property
    def coordinate_scale(self) -> th.Tensor:
        """The per-coordinate scale (Student-t scale or Gaussian std), shape ``(D,)``."""
        scale: th.Tensor = getattr(self, self._scale_name)
        return scale

    @property
    def degrees_of_freedom(self) -> float:
        """The common degrees of freedom of the coordinates (``inf``: Gaussian)."""
        return math.inf

    def set_location_scale(self, loc: np.ndarray, scale: np.ndarray) -> None:
        """
        Replace the location and scale (the degrees of freedom stay), e.g. by a step control after :meth:`update`.

        :raises ValueError: unless ``loc`` is finite and ``scale`` finite and > 0, of the distribution's shape
        """
        loc, scale = np.asarray(loc, dtype=np.float64), np.asarray(scale, dtype=np.float64)
        if loc.shape != (self.dim,) or scale.shape != (self.dim,):
            raise ValueError(f"loc and scale must have shape ({self.dim},), got {loc.shape} and {scale.shape}")
        self._set_location_scale(loc, scale)

    def log_scale(self) -> th.Tensor:
        """Log of the per-coordinate scale (Student-t scale or Gaussian std), shape ``(D,)``."""
        return self.coordinate_scale.log()

    def _set_location_scale(self, loc: np.ndarray, scale: np.ndarray) -> None:
        """Validate and store the location and scale buffers (re-registered if ``D`` changes)."""
        name = self._scale_name
        loc_t, scale_t = _as_buffer(loc), _as_buffer(scale)
        if loc_t.ndim != 1 or loc_t.shape != scale_t.shape or loc_t.numel() == 0:
            raise ValueError(f"loc and {name} must be non-empty 1-D arrays of one shape, got {loc_t.shape}, {scale_t.shape}")
        if not bool(th.isfinite(loc_t).all()) or not bool((scale_t > 0).all()) or not bool(th.isfinite(scale_t).all()):
            raise ValueError(f"loc must be finite and {name} finite and > 0")
        for buffer_name, value in (("loc", loc_t), (name, scale_t)):
            current = getattr(self, buffer_name)
            if current.shape == value.shape:
                current.copy_(value)
            else:
                setattr(self, buffer_name, value)

    @abstractmethod
    def clone(self) -> SearchDistribution:
        """A new distribution of this class with a copy of this one's state."""

    def sample(self, n: int, generator: th.Generator | None = None, mirrored: bool = False) -> th.Tensor:
        """
        Draw ``n`` parameter vectors, float64 of shape ``(n, D)``.

        With ``mirrored`` (antithetic sampling, Brockhoff et al. 2010) ``n`` must be even: ``n / 2`` standard draws
        ``t`` give the pairs ``loc + scale * t`` and ``loc - scale * t`` (rows ``2i`` and ``2i + 1``). Each row is
        still distributed as the distribution itself (it is symmetric), so ``log_prob`` and the temperature solve apply
        unchanged; only the rows' independence is given up.
        """
        n = check_int("n", n, low=0)
        scale = getattr(self, self._scale_name)
        if not mirrored:
            return self.loc + scale * self._standard_sample(n, generator)
        if n % 2:
            raise ValueError(f"mirrored sampling draws pairs: n must be even, got {n}")
        half = self._standard_sample(n // 2, generator)
        return self.loc + scale * th.stack([half, -half], dim=1).reshape(n, self.dim)

    @abstractmethod
    def _standard_sample(self, n: int, generator: th.Generator | None) -> th.Tensor:
        """``n`` standard draws ``(n, D)`` (location 0, scale 1), float64."""

    @abstractmethod
    def log_prob(self, theta: th.Tensor) -> th.Tensor:
        """Log-density of each row of ``theta`` ``(n, D)``, summed over coordinates: shape ``(n,)``."""

    @abstractmethod
    def entropy_per_param(self) -> float:
        """Differential entropy per coordinate (nats)."""

    @abstractmethod
    def update(self, samples: np.ndarray, weights: np.ndarray) -> None:
        """Replace the state by the update from weighted samples ``(J, D)`` with weights ``(J,)``."""


class DeferredSample:
    """
    ``n`` draws from a distribution as it is now, made later: the distribution is cloned, and the draw uses its own
    generator seeded with ``seed``, so calling it at any time (or several times) gives the same ``(n, D)`` float32
    tensor. The acting ensemble is drawn this way (:meth:`ParameterPolicy.set_acting_params
    <sb3_vbppe.common.policies.ParameterPolicy.set_acting_params>`): only if something acts.

    :param distribution: the distribution (copied)
    :param n: number of draws
    :param seed: seed of the draw's generator
    """

    def __init__(self, distribution: SearchDistribution, n: int, seed: int) -> None:
        self.distribution = distribution.clone()
        self.n = check_int("n", n, low=0)
        self.seed = int(seed)

    def __call__(self) -> th.Tensor:
        return self.distribution.sample(self.n, th.Generator().manual_seed(self.seed)).float()


def _as_buffer(value: np.ndarray | float) -> th.Tensor:
    return th.as_tensor(np.asarray(value, dtype=np.float64)).clone()


class DiagonalStudentT(SearchDistribution):
    """
    VBPPE's search distribution: independent Student-t coordinates with a common ``df``.

    ``df = math.inf`` is the Gaussian limit ``N(loc, scale**2)``: VBPPE's initial ``N(0, init_std**2)`` is this class
    with ``df = inf``, and eq. (6) gives it a finite ``df`` at the first update.

    :param df: degrees of freedom ``nu`` > 0, or ``math.inf``
    :param loc: location ``(D,)``
    :param scale: scale ``(D,)``, > 0
    :param prior: Normal-Gamma prior used by :meth:`update`
    :param eq6_scale: scale reading of eq. (6) used by :meth:`update` (see :data:`~sb3_vbppe.common.normal_gamma.Eq6Scale`)
    """

    _scale_name = "scale"

    def __init__(
        self,
        df: float,
        loc: np.ndarray,
        scale: np.ndarray,
        prior: NormalGammaPrior = NormalGammaPrior(),
        eq6_scale: Eq6Scale = "results",
    ) -> None:
        super().__init__()
        self.prior = prior
        self.eq6_scale = eq6_scale
        self.df: th.Tensor
        self.loc: th.Tensor
        self.scale: th.Tensor
        self.register_buffer("df", _as_buffer(df))
        self.register_buffer("loc", _as_buffer(loc))
        self.register_buffer("scale", _as_buffer(scale))
        self._set(df, loc, scale)

    def _set(self, df: float, loc: np.ndarray, scale: np.ndarray) -> None:
        if not float(df) > 0.0:
            raise ValueError(f"df must be > 0 (or math.inf), got {df}")
        self._set_location_scale(loc, scale)
        self.df.copy_(_as_buffer(df))

    @property
    def degrees_of_freedom(self) -> float:
        return float(self.df)

    @property
    def is_gaussian(self) -> bool:
        """Whether ``df`` is infinite (the Gaussian limit)."""
        return math.isinf(float(self.df))

    def _torch_dist(self) -> th.distributions.Distribution:
        if self.is_gaussian:
            return th.distributions.Normal(self.loc, self.scale, validate_args=False)
        return th.distributions.StudentT(self.df, self.loc, self.scale, validate_args=False)

    def clone(self) -> DiagonalStudentT:
        return DiagonalStudentT(float(self.df), self.loc.numpy(), self.scale.numpy(), self.prior, self.eq6_scale)

    def _standard_sample(self, n: int, generator: th.Generator | None) -> th.Tensor:
        if self.is_gaussian:
            return th.randn((n, self.dim), generator=generator, dtype=th.float64)
        return sample_standard_t(float(self.df), (n, self.dim), generator)

    def log_prob(self, theta: th.Tensor) -> th.Tensor:
        return self._torch_dist().log_prob(th.as_tensor(theta, dtype=th.float64)).sum(dim=-1)

    def entropy_per_param(self) -> float:
        return student_t_entropy_per_param(float(self.df), self.scale.numpy())

    def update(self, samples: np.ndarray, weights: np.ndarray) -> None:
        """Eq. (6): the weighted Normal-Gamma posterior's Student-t, with this distribution's prior and scale reading."""
        params = weighted_parameter_posterior(samples, weights, self.prior, self.eq6_scale)
        self._set(float(params.df), params.loc, params.scale)


class DiagonalGaussian(SearchDistribution):
    """
    Independent Gaussian coordinates: VBPPE's initial ``N(0, init_std**2)`` and EPHE-RW's search distribution.

    :param mean: mean ``(D,)``
    :param std: standard deviation ``(D,)``, > 0
    :param min_std: floor on the standard deviation applied by :meth:`update` (the paper's EPHE-RW: 1e-3)
    """

    _scale_name = "std"

    def __init__(self, mean: np.ndarray, std: np.ndarray, min_std: float = 0.0) -> None:
        super().__init__()
        self.min_std = check_real("min_std", min_std, low=0.0)
        self.loc: th.Tensor
        self.std: th.Tensor
        self.register_buffer("loc", _as_buffer(mean))
        self.register_buffer("std", _as_buffer(std))
        self._set(mean, std)

    def _set(self, mean: np.ndarray, std: np.ndarray) -> None:
        self._set_location_scale(mean, std)

    def clone(self) -> DiagonalGaussian:
        return DiagonalGaussian(self.loc.numpy(), self.std.numpy(), self.min_std)

    def _standard_sample(self, n: int, generator: th.Generator | None) -> th.Tensor:
        return th.randn((n, self.dim), generator=generator, dtype=th.float64)

    def log_prob(self, theta: th.Tensor) -> th.Tensor:
        dist = th.distributions.Normal(self.loc, self.std, validate_args=False)
        return dist.log_prob(th.as_tensor(theta, dtype=th.float64)).sum(dim=-1)

    def entropy_per_param(self) -> float:
        return gaussian_entropy_per_param(self.std.numpy())

    def set_location_scale(self, loc: np.ndarray, scale: np.ndarray) -> None:
        """As the base class's, with this distribution's ``min_std`` floor on the scale (as :meth:`update` applies it)."""
        super().set_location_scale(loc, np.maximum(np.asarray(scale, dtype=np.float64), self.min_std))

    def update(self, samples: np.ndarray, weights: np.ndarray) -> None:
        """
        Weighted maximum likelihood (EPHE-RW) with this distribution's ``min_std`` floor. With ``min_std=0`` a
        coordinate whose weighted samples all coincide would get ``std = 0``; it gets :data:`SMALLEST_STD` instead, so
        the distribution stays proper (its log-density and entropy finite).
        """
        mean, std = weighted_gaussian_mle(samples, weights, self.min_std)
        self._set(mean, np.maximum(std, SMALLEST_STD))
