"""
Options that are small objects (reward models, step controls), spelled as their constructor call.

:class:`Spelled` gives such an object its ``repr`` (the call that constructs it), equality by that spelling, and a
pickled form without its state (which goes with the model's state dicts, rebuilt when the algorithm binds it);
:func:`parse_spelling` reads the spelling back from a hyperparameter file without evaluating anything.
"""

from __future__ import annotations

import ast
from collections.abc import Mapping
from typing import Any, ClassVar, TypeVar

from torch import nn

T = TypeVar("T")


class Spelled:
    """An option object whose ``repr`` is its constructor call (:meth:`_arguments`) and whose state is not pickled."""

    #: attributes set when bound to an algorithm, left out of the pickled configuration
    _bound_attributes: ClassVar[tuple[str, ...]] = ()

    def _arguments(self) -> dict[str, Any]:
        """The constructor arguments that differ from their defaults (for ``repr``)."""
        return {}

    def state_modules(self) -> dict[str, nn.Module]:
        """The state, by attribute name (saved, loaded and rolled back with the search state)."""
        return {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{key}={value!r}' for key, value in self._arguments().items())})"

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and repr(other) == repr(self)

    def __hash__(self) -> int:
        return hash(repr(self))

    def __getstate__(self) -> dict[str, Any]:
        # The configuration only: the state goes with the model's state dicts, and binding rebuilds it after load.
        state = dict(self.__dict__)
        for name in (*self._bound_attributes, *self.state_modules()):
            state.pop(name, None)
        return state


def parse_spelling(text: str, classes: Mapping[str, type[T]], argument: str, example: str) -> T:
    """
    The object ``text`` spells: one of ``classes`` called with literal keyword arguments (e.g. ``"PooledNoise(probes=4)"``);
    nothing is evaluated.

    :param argument: the argument's name, for the message
    :param example: an example spelling, for the message
    :raises ValueError: if ``text`` is not such a call, or the class refuses the arguments
    """
    try:
        call = ast.parse(text.strip(), mode="eval").body
        if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and not call.args):
            raise ValueError
        kwargs = {keyword.arg: ast.literal_eval(keyword.value) for keyword in call.keywords if keyword.arg is not None}
        if len(kwargs) != len(call.keywords) or call.func.id not in classes:
            raise ValueError
    except (SyntaxError, ValueError) as error:
        raise ValueError(
            f"{argument}={text!r} is not the spelling of one of {sorted(classes)} called with literal keyword "
            f"arguments, e.g. {example!r}"
        ) from error
    try:
        return classes[call.func.id](**kwargs)
    except TypeError as error:  # an argument the class does not take
        raise ValueError(f"{argument}={text!r}: {error}") from error
