"""Sphinx configuration of the sb3-vbppe documentation (MyST Markdown, furo, autodoc with type hints).

Build: ``python -m sphinx -W --keep-going -n -b html docs docs/_build/html`` (``pip install -e ".[docs]"``).
"""

import importlib.util
import os
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, ROOT)  # the checkout's package, also without an install

with open(os.path.join(ROOT, "sb3_vbppe", "version.txt")) as file_handler:
    release = file_handler.read().strip()
version = release

project = "sb3-vbppe"
author = "sb3-vbppe developers"
copyright = "2026, sb3-vbppe developers"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.viewcode",
    "sphinx_autodoc_typehints",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build"]

# MyST: `$...$` maths, ::: fences, and anchors for the headings (docs/algorithm.md links its own sections by them)
myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

# autodoc: members in source order, type hints in the descriptions (sphinx-autodoc-typehints)
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "description"
# The extras' libraries are mocked only where they are missing (CI builds with every extra installed)
autodoc_mock_imports = [name for name in ("ray", "rl_zoo3", "optuna") if importlib.util.find_spec(name) is None]
always_document_param_types = False
typehints_fully_qualified = False

html_theme = "furo"
html_title = f"sb3-vbppe {release}"

# Warnings are errors in CI (-W --keep-going). Nitpicky (-n) where practical: references into the package must
# resolve; names of other libraries (no intersphinx: the build needs no network) are not checked.
nitpick_ignore_regex = [
    ("py:.*", r"(th|torch|np|numpy|nn|gym|gymnasium|spaces|stable_baselines3|sb3_contrib|ray|rl_zoo3|optuna)\..*"),
    ("py:.*", r"(Tensor|ndarray|NDArray|Generator|Module|Space|Box|Discrete|VecEnv|GymEnv|MaybeCallback)"),
    ("py:.*", r"(BaseAlgorithm|BaseCallback|BasePolicy|FlattenExtractor|Logger|Schedule|TensorDict)"),
    ("py:.*", r"(typing|collections|pathlib|io|abc|enum|dataclasses)\..*"),
    ("py:.*", r"(Any|Callable|Iterable|Iterator|Sequence|Mapping|Literal|TypeVar|Self.*|np\.float64|float64)"),
    ("py:data", r"Ellipsis"),
]
suppress_warnings = [
    # Headings of the included results pages need not step one level at a time
    "myst.header",
    # Names imported under TYPE_CHECKING (VecEnv, BaseCallback) cannot be evaluated; the signature still shows them
    "sphinx_autodoc_typehints.forward_reference",
]


def _find(target: str, module: str | None, klass: str | None) -> object | None:
    """The package object a reference names (absolute, or relative to the current class or module), or ``None``."""
    import importlib

    for name in filter(None, [target, klass and module and f"{module}.{klass}.{target}", module and f"{module}.{target}"]):
        if not name.startswith("sb3_vbppe"):
            continue
        parts = name.split(".")
        for split in range(len(parts), 0, -1):
            try:
                obj: object = importlib.import_module(".".join(parts[:split]))
            except ImportError:
                continue
            try:
                for attribute in parts[split:]:
                    obj = getattr(obj, attribute)
            except AttributeError:
                break
            return obj
    return None


def _resolve_package_names(app, env, node, contnode):  # type: ignore[no-untyped-def]
    """
    Resolve a reference to a re-exported name (``sb3_vbppe.distributed.RayEvaluator``) to where the object is
    documented (``sb3_vbppe.distributed.ray_evaluator.RayEvaluator``), the API pages documenting each object once,
    in its defining module. A reference to an object that exists but has no entry of its own (a private method, a
    module constant without a doc comment) is shown as text; any other missing reference still warns.
    """
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"]
    obj = _find(target, node.get("py:module"), node.get("py:class"))
    if obj is None:
        return None
    canonical = getattr(obj, "__name__", None) if type(obj).__name__ == "module" else None
    if canonical is None and hasattr(obj, "__module__") and hasattr(obj, "__qualname__"):
        canonical = f"{obj.__module__}.{obj.__qualname__}"
    domain = env.get_domain("py")
    if canonical and canonical != target:
        found = domain.resolve_any_xref(env, node["refdoc"], app.builder, canonical, node, contnode)
        if found:
            return found[0][1]
    return contnode


def _skip_foreign(app, what, name, obj, skip, options):  # type: ignore[no-untyped-def]
    """Skip members imported from other libraries (e.g. SB3's ``maybe_make_env`` in ``sb3_vbppe.common.base``)."""
    module = getattr(obj, "__module__", None)
    if what == "module" and isinstance(module, str) and not module.startswith("sb3_vbppe"):
        return True
    return None


def setup(app):  # type: ignore[no-untyped-def]
    app.connect("missing-reference", _resolve_package_names)
    app.connect("autodoc-skip-member", _skip_foreign)
