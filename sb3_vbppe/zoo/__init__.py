"""
rl-baselines3-zoo with VBPPE and EPHE-RW registered, without forking it (``pip install "sb3-vbppe[zoo]"``).

``python -m sb3_vbppe.zoo [train|enjoy|record_video|push_to_hub|load_from_hub] <rl_zoo3 arguments>`` adds the two
algorithms to rl_zoo3's algorithm table, their Optuna search spaces (:mod:`sb3_vbppe.zoo.samplers`) to its
hyperparameter-search tables, and hands over to rl_zoo3's own ``train`` (the default), ``enjoy``, ``record_video``,
``push_to_hub`` or ``load_from_hub``, so every zoo option works as usual and runs land in the zoo's layout
(``logs/<algo>/<env>_<n>/``: monitor csv, ``evaluations.npz``, TensorBoard with ``-tb``, ``<env>/config.yml``, the
saved model)::

    python -m sb3_vbppe.zoo --algo vbppe --env Pendulum-v1 --seed 0
    python -m sb3_vbppe.zoo enjoy --algo vbppe --env Pendulum-v1 -f logs --no-render -n 1000
    python -m sb3_vbppe.zoo record_video --algo vbppe --env Pendulum-v1 -f logs -n 200 -o videos
    python -m sb3_vbppe.zoo push_to_hub --algo vbppe --env Pendulum-v1 -f logs -orga <user> -m "VBPPE on Pendulum"
    python -m sb3_vbppe.zoo load_from_hub --algo vbppe --env Pendulum-v1 -f logs -orga <user>
    python -m sb3_vbppe.zoo --algo vbppe --env MountainCarContinuous-v0 -optimize --n-trials 20

The algorithm names are ``vbppe`` and ``ephe_rw``. Their hyperparameter files ship with the package
(``sb3_vbppe/zoo/hyperparams/<algo>.yml``, :func:`hyperparams_file`); when training one of them without
``-conf``/``--conf-file`` that file is passed to rl_zoo3 (which would otherwise look for
``rl_zoo3/hyperparams/<algo>.yml``). ``-conf`` still selects any other file. :func:`load_entry` reads one entry of
the shipped files as rl_zoo3 does. The hyperparameter search (``-optimize``) samples the spaces of
:mod:`sb3_vbppe.zoo.samplers` and evaluates each trial's model once per iteration
(:class:`~sb3_vbppe.zoo.callbacks.IterationTrialEvalCallback`).

``record_video``, ``push_to_hub`` and ``load_from_hub`` are rl_zoo3 modules without a function to call: they run as
``__main__`` (:data:`SCRIPT_COMMANDS`), in this process, after the registration. The two Hub scripts of rl_zoo3 2.9
predate renames in the Hub libraries; :func:`hub_compatibility` bridges them while such a command runs.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.resources
import runpy
import sys
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any, NoReturn

from sb3_vbppe.common.base import ParameterExplorationAlgorithm
from sb3_vbppe.ephe_rw import EPHERW
from sb3_vbppe.vbppe import VBPPE

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

#: The names under which the algorithms are registered in rl_zoo3
ZOO_ALGOS: dict[str, type[ParameterExplorationAlgorithm]] = {"vbppe": VBPPE, "ephe_rw": EPHERW}
#: The rl_zoo3 scripts ``python -m sb3_vbppe.zoo`` runs (the first argument; ``train`` when it is none of them)
COMMANDS = ("train", "enjoy", "record_video", "push_to_hub", "load_from_hub")
#: The commands that are rl_zoo3 modules run as ``__main__`` (``rl_zoo3.<command>``), having no function to call
SCRIPT_COMMANDS = ("record_video", "push_to_hub", "load_from_hub")


def register() -> None:
    """
    Add VBPPE and EPHE-RW to rl_zoo3's algorithm table and their samplers and converters to its hyperparameter-search
    tables (idempotent). The tables are rl_zoo3's module-level dicts, updated in place, so rl_zoo3's ``train``,
    ``enjoy`` and ``ExperimentManager`` see the algorithms when called in the same process. The ``ExperimentManager``'s
    trial evaluation becomes :class:`~sb3_vbppe.zoo.callbacks.IterationTrialEvalCallback`, which evaluates each of
    our models once (rl_zoo3's behaviour for every other algorithm).

    :raises ModuleNotFoundError: if rl_zoo3 is not installed
    """
    try:
        from rl_zoo3 import exp_manager, hyperparams_opt, utils
    except ModuleNotFoundError as error:
        raise ModuleNotFoundError(f'{error}: the zoo runner needs the `zoo` extra (pip install "sb3-vbppe[zoo]")') from error

    from sb3_vbppe.zoo.callbacks import IterationTrialEvalCallback
    from sb3_vbppe.zoo.samplers import CONVERTERS, SAMPLERS

    for name, algo in ZOO_ALGOS.items():
        utils.ALGOS[name] = algo
    # The one replacement: the trial evaluation of -optimize, a subclass that changes nothing for other algorithms
    exp_manager.TrialEvalCallback = IterationTrialEvalCallback  # type: ignore[misc]
    hyperparams_opt.HYPERPARAMS_SAMPLER.update(SAMPLERS)
    # The converters (training from a stored trial) are newer than the samplers in rl_zoo3
    converters = getattr(hyperparams_opt, "HYPERPARAMS_CONVERTER", None)
    if converters is not None:
        converters.update(CONVERTERS)


def hyperparams_file(algo: str) -> Traversable:
    """
    The shipped rl_zoo3 hyperparameter file of ``algo``.

    :param algo: ``"vbppe"`` or ``"ephe_rw"``
    :return: the package resource ``sb3_vbppe/zoo/hyperparams/<algo>.yml``
    :raises KeyError: for another name
    """
    if algo not in ZOO_ALGOS:
        raise KeyError(f"no shipped hyperparameter file for {algo!r}; the algorithms are {sorted(ZOO_ALGOS)}")
    return importlib.resources.files(__name__) / "hyperparams" / f"{algo}.yml"


def load_entry(algo: str, env_id: str) -> dict[str, Any]:
    """
    One entry of a shipped hyperparameter file (:func:`hyperparams_file`), as rl_zoo3 would read it: the yml mapping of
    ``env_id``, with a ``policy_kwargs`` string evaluated the way rl_zoo3's ``ExperimentManager`` does (a Python
    expression in which ``nn`` and ``th`` are ``torch.nn`` and ``torch``, e.g.
    ``"dict(net_arch=[40, 40], activation_fn=nn.Tanh)"``). Everything else is returned as written, ``n_envs``,
    ``n_timesteps`` and ``policy`` included.

    :param algo: ``"vbppe"`` or ``"ephe_rw"`` (any letter case)
    :param env_id: an environment id with an entry in that file, e.g. ``"Pendulum-v1"``
    :return: a new dict of the entry's settings on every call
    :raises ValueError: if ``algo`` is not one of :data:`ZOO_ALGOS`, or the file has no entry for ``env_id``
    :raises ModuleNotFoundError: if PyYAML is not installed (it comes with the ``zoo`` extra)
    """
    import torch as th
    from torch import nn

    try:
        import yaml
    except ModuleNotFoundError as error:
        raise ModuleNotFoundError(
            f'{error}: reading the hyperparameter files needs the `zoo` extra (pip install "sb3-vbppe[zoo]")'
        ) from error

    name = algo.lower()
    if name not in ZOO_ALGOS:
        raise ValueError(f"algo must be one of {sorted(ZOO_ALGOS)}, got {algo!r}")
    entries = yaml.safe_load(hyperparams_file(name).read_text())
    if env_id not in entries:
        raise ValueError(f"env_id {env_id!r} has no entry in {name}.yml; the entries are {sorted(entries)}")
    entry = dict(entries[env_id])
    if isinstance(entry.get("policy_kwargs"), str):
        # rl_zoo3 evaluates the string in its module, which has imported torch as th and torch.nn as nn
        entry["policy_kwargs"] = eval(entry["policy_kwargs"], {"nn": nn, "th": th, "dict": dict})
    return entry


class _OptionReader(argparse.ArgumentParser):
    """An argument parser that raises ``ValueError`` instead of exiting."""

    def error(self, message: str) -> NoReturn:
        raise ValueError(message)


def packaged_config_algo(args: Sequence[str]) -> str | None:
    """
    The algorithm whose shipped hyperparameter file a ``train`` command line needs: its ``--algo`` if that is one of
    :data:`ZOO_ALGOS` and no ``-conf``/``--conf-file`` is given, else ``None``.

    The two options are read as rl_zoo3's parser reads them (``--algo=x`` and unambiguous prefixes included); a line
    that parser would reject is left to it (``None``).

    :param args: rl_zoo3 ``train`` arguments (without the command)
    :return: ``"vbppe"``, ``"ephe_rw"`` or ``None``
    """
    parser = _OptionReader(add_help=False)
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("-conf", "--conf-file", default=None)
    try:
        known, _ = parser.parse_known_args(list(args))
    except ValueError:
        return None
    if known.conf_file is None and known.algo in ZOO_ALGOS:
        return str(known.algo)
    return None


#: Marks an attribute that :func:`hub_compatibility` added (deleted afterwards)
_MISSING = object()


@contextlib.contextmanager
def hub_compatibility() -> Iterator[None]:
    """
    While the block runs, bridge two renames between rl_zoo3 2.9's Hub scripts and the Hub libraries it now gets
    (each only where the installed libraries need it; both are undone afterwards):

    * ``rl_zoo3.push_to_hub`` imports ``generate_metadata`` from ``huggingface_sb3.push_to_hub``, which
      sb3-team-hf-integration 3.2 (the ``huggingface_sb3`` that rl_zoo3 2.9 requires) renamed ``_generate_metadata``,
      returning a ``ModelCardData``: ``generate_metadata`` is provided as ``_generate_metadata(...).to_dict()``, the
      dict that huggingface-sb3 3.0's function returned.
    * ``rl_zoo3.load_from_hub`` downloads the optional ``vec_normalize.pkl`` and expects ``requests``' ``HTTPError`` if
      the repository has none (every model trained without ``VecNormalize``); huggingface_hub 1.0 and later raise
      ``RemoteEntryNotFoundError``, no longer a ``requests`` error: ``huggingface_sb3.load_from_hub`` re-raises a
      missing file's error as ``requests.exceptions.HTTPError``. Other errors (no network, no such repository) pass.
    """
    patches: list[tuple[Any, str, Any]] = []  # (module, name, the value before, or _MISSING)
    try:
        import huggingface_sb3

        # The module (the package's attribute of that name is its function push_to_hub)
        sb3_push = importlib.import_module("huggingface_sb3.push_to_hub")
    except ModuleNotFoundError:
        yield
        return
    renamed = getattr(sb3_push, "_generate_metadata", None)
    if not hasattr(sb3_push, "generate_metadata") and renamed is not None:

        def generate_metadata(model_name: str, env_id: str, mean_reward: float, std_reward: float) -> dict[str, Any]:
            metadata = renamed(model_name, env_id, mean_reward, std_reward)
            return dict(metadata.to_dict()) if hasattr(metadata, "to_dict") else dict(metadata)

        patches.append((sb3_push, "generate_metadata", _MISSING))
        sb3_push.generate_metadata = generate_metadata  # type: ignore[attr-defined]
    missing_file = _missing_remote_file_error()
    if missing_file is not None:
        import requests

        download = huggingface_sb3.load_from_hub

        def load_from_hub(repo_id: str, filename: str) -> str:
            try:
                return str(download(repo_id, filename))
            except missing_file as error:
                raise requests.exceptions.HTTPError(f"{filename} is not in {repo_id}: {error}") from error

        patches.append((huggingface_sb3, "load_from_hub", download))
        huggingface_sb3.load_from_hub = load_from_hub
    try:
        yield
    finally:
        for module, name, before in reversed(patches):
            if before is _MISSING:
                delattr(module, name)
            else:
                setattr(module, name, before)


def _missing_remote_file_error() -> type[Exception] | None:
    """huggingface_hub's error for a file a repository lacks, if it is not ``requests``' ``HTTPError`` (hub >= 1.0)."""
    try:
        import requests
        from huggingface_hub import errors
    except ImportError:
        return None
    error = getattr(errors, "RemoteEntryNotFoundError", None) or getattr(errors, "EntryNotFoundError", None)
    if not (isinstance(error, type) and issubclass(error, Exception)) or issubclass(error, requests.exceptions.HTTPError):
        return None
    return error


def main(argv: Sequence[str] | None = None) -> None:
    """
    ``python -m sb3_vbppe.zoo [train|enjoy|record_video|push_to_hub|load_from_hub] <rl_zoo3 arguments>``: register the
    algorithms (:func:`register`) and run rl_zoo3's ``train`` (default) or ``enjoy``, or the module
    ``rl_zoo3.<command>`` as ``__main__`` for the others (:data:`SCRIPT_COMMANDS`; the Hub scripts inside
    :func:`hub_compatibility`); ``train`` of ``vbppe``/``ephe_rw`` without ``-conf`` reads the shipped file
    (:func:`packaged_config_algo`, :func:`hyperparams_file`). ``sys.argv`` is restored afterwards.

    :param argv: the arguments (default: ``sys.argv[1:]``)
    """
    args = list(sys.argv[1:] if argv is None else argv)
    command = args.pop(0) if args and args[0] in COMMANDS else "train"
    register()
    saved_argv = sys.argv
    with contextlib.ExitStack() as stack:
        algo = packaged_config_algo(args) if command == "train" else None
        if algo is not None:
            path = stack.enter_context(importlib.resources.as_file(hyperparams_file(algo)))
            args += ["--conf-file", str(path)]
        # argparse names the program after argv[0] in its usage and error messages
        sys.argv = [f"python -m sb3_vbppe.zoo {command}", *args]
        try:
            if command == "enjoy":
                from rl_zoo3.enjoy import enjoy

                enjoy()
            elif command in SCRIPT_COMMANDS:
                if command != "record_video":
                    stack.enter_context(hub_compatibility())
                # As `python -m rl_zoo3.<command>`, but in this process (the registered tables) and with our argv[0]
                runpy.run_module(f"rl_zoo3.{command}", run_name="__main__")
            else:
                from rl_zoo3.train import train

                train()
        finally:
            sys.argv = saved_argv
