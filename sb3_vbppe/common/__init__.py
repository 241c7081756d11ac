"""
The VBPPE / EPHE-RW mathematics as small pure functions and two torch search distributions.

This is the one public module for them: ``from sb3_vbppe.common import solve_temperature, ...``.
"""

from sb3_vbppe.common.distributions import (
    DiagonalGaussian,
    DiagonalStudentT,
    SearchDistribution,
    gaussian_entropy_per_param,
    sample_standard_t,
    student_t_entropy_per_param,
)
from sb3_vbppe.common.normal_gamma import (
    EQ6_SCALES,
    Eq6Scale,
    NormalGammaPosterior,
    NormalGammaPrior,
    StudentTParams,
    check_weights,
    mean_reward_posterior,
    normal_gamma_posterior,
    weighted_gaussian_mle,
    weighted_parameter_posterior,
)
from sb3_vbppe.common.temperature import BETA_RANGE, SolveStatus, TemperatureSolution, solve_temperature

__all__ = [
    "BETA_RANGE",
    "EQ6_SCALES",
    "DiagonalGaussian",
    "DiagonalStudentT",
    "Eq6Scale",
    "NormalGammaPosterior",
    "NormalGammaPrior",
    "SearchDistribution",
    "SolveStatus",
    "StudentTParams",
    "TemperatureSolution",
    "check_weights",
    "gaussian_entropy_per_param",
    "mean_reward_posterior",
    "normal_gamma_posterior",
    "sample_standard_t",
    "solve_temperature",
    "student_t_entropy_per_param",
    "weighted_gaussian_mle",
    "weighted_parameter_posterior",
]
