"""
The token spelling of the Pendulum protocol's variants before 0.3.0 (``vbppe_J26_K1_R0_Gnone_C``): the names under
which the recorded runs of ``benchmarks/results`` were written and which their pages' commands use. Kept so that
those commands still run; new variants are named settings (:mod:`benchmarks.variants`).

Each token after the algorithm sets one thing: ``J<n>`` population, ``K<n>`` episodes per candidate, ``L<n>`` reused
iterations, ``A<h>x<h>...`` hidden layers (``A0``: linear), ``S<x>`` init_std, ``D<x>`` KL bound, ``E<x>`` ESS
fraction, ``R<n>`` the reward regression over ``n`` earlier iterations (``GaussianProcess(history=n)``), ``G<kernel>``
its 0.2.0 kernel (``none``: ``SampleMean()``, ``independent``: ``PooledNoise()``, ``linear``: experimental), ``O``
its per-iteration offsets (experimental), ``M`` mirrored sampling, ``C`` common random numbers, ``Z`` observation
normalisation; with ``Gindependent``, ``P<m>``, ``V<x>`` and ``U<n>`` are ``PooledNoise``'s ``probes``, ``scale`` and
``pool``; ``Q<n>`` is the prototype :class:`benchmarks.research.action_kernel.ActionKernelVBPPE`. ``N`` (with ``P``,
``V``, ``W``, ``X``, ``Y``) named the noise-probe prototype ``benchmarks/noise_probes.py``, retired in 0.3.0: the
package's ``PooledNoise(probes=...)`` replaces it; its runs were made with the code at commit c65a234.
"""

from __future__ import annotations

import warnings
from typing import Any

#: The algorithms of the token spelling and their settings beyond the paper's
ALGOS: dict[str, tuple[str, dict[str, Any]]] = {"vbppe": ("VBPPE", {}), "ephe_rw": ("EPHERW", {"min_std": 1e-3})}


def variant_name(algo: str, population: int, episodes: int, reuse: int = 0) -> str:
    return f"{algo}_J{population}_K{episodes}" + (f"_L{reuse}" if reuse else "")


def parse_variant(name: str) -> tuple[str, int, int, int]:
    """``(algo, J, K, L)`` of a token name."""
    algo = next((a for a in ALGOS if name.startswith(a + "_")), None)
    if algo is None:
        raise ValueError(f"{name!r} is neither a named variant (benchmarks.variants) nor a token name")
    tokens = {token[0]: token[1:] for token in name[len(algo) + 1 :].split("_")}
    return algo, int(tokens["J"]), int(tokens["K"]), int(tokens.get("L", 0))


def is_token_name(name: str) -> bool:
    """Whether ``name`` is in the token spelling."""
    try:
        parse_variant(name)
    except (ValueError, KeyError, StopIteration):
        return False
    return True


def variant_kwargs(name: str) -> dict[str, Any]:
    """The constructor arguments of a token name, in the 0.3.0 spelling (see the module docstring)."""
    from sb3_vbppe.vbppe.reward_models import from_020_spelling

    algo, population, episodes, reuse = parse_variant(name)
    tokens = {token[0]: token[1:] for token in name[len(algo) + 1 :].split("_")}
    if "N" in tokens:
        raise ValueError(
            f"variant {name}: N named the noise-probe prototype, retired in 0.3.0 (its runs were made with the code "
            "at commit c65a234); the package's PooledNoise(probes=...) replaces it"
        )
    kwargs: dict[str, Any] = dict(ALGOS[algo][1], population_size=population, n_eval_episodes=episodes)
    if reuse:
        kwargs["reuse_iterations"] = reuse
    if "A" in tokens:
        kwargs["policy_kwargs"] = dict(net_arch=[int(h) for h in tokens["A"].split("x") if int(h) > 0])
    for token, key in (("S", "init_std"), ("D", "kl_bound"), ("E", "ess_fraction")):
        if token in tokens:
            kwargs[key] = float(tokens[token])
    for token, key in (("M", "mirrored_sampling"), ("C", "common_random_numbers"), ("Z", "normalize_observations")):
        if token in tokens:
            kwargs[key] = True
    if "R" in tokens or "G" in tokens:
        options: dict[str, Any] = {}
        if "G" in tokens:
            options["kernel"] = tokens["G"]
        if "O" in tokens:
            options["iteration_offsets"] = True
        if tokens.get("G") == "independent":
            noise = {"P": ("noise_probes", int), "V": ("noise_scale", float), "U": ("noise_pool", int)}
            options |= {key: kind(tokens[t]) for t, (key, kind) in noise.items() if t in tokens}
        history = int(tokens["R"]) if "R" in tokens else None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            kwargs["reward_model"] = from_020_spelling("regression", history, options)
    elif {"P", "V", "U"} & set(tokens):
        raise ValueError(f"variant {name}: P, V and U are PooledNoise's options (Gindependent)")
    if "Q" in tokens:
        if "R" not in tokens:
            raise ValueError(f"variant {name}: Q (the action-kernel prototype) needs R<n>")
        kwargs["action_states"] = int(tokens["Q"])
    return kwargs


def variant_class(name: str) -> type:
    """The class a token name trains: the ``Q`` token's research prototype, else VBPPE or EPHE-RW."""
    from sb3_vbppe import EPHERW, VBPPE

    algo = parse_variant(name)[0]
    if "Q" in {token[0] for token in name[len(algo) + 1 :].split("_")}:
        from benchmarks.research.action_kernel import ActionKernelVBPPE

        return ActionKernelVBPPE
    return {"VBPPE": VBPPE, "EPHERW": EPHERW}[ALGOS[algo][0]]
