"""The body attributes as typer options: one ``--<name>`` flag per declared attribute.

:func:`attribute_options` rewrites a command function's signature (typer reads
``inspect.signature``, which honours ``__signature__``) so that its ``attrs`` parameter becomes
one optional string option per attribute, in registry order, and the function receives them
as one dict. A command thus names no attribute, and a newly declared one gets its flag.

Example
-------
>>> @attribute_options()
... def edit(output: str, attrs: dict, lock: list = ()):
...     return attrs
>>> list(inspect.signature(edit).parameters)[:3]
['output', 'height', 'weight']
>>> edit("out.ply", waist="-4cm")["waist"], edit("out.ply")["height"]
('-4cm', None)
"""

from __future__ import annotations

import functools
import inspect
from typing import Callable, Optional, TypeVar

import typer

from .attributes import DEFAULT, AttributeRegistry, BodyAttribute

__all__ = ["attribute_options", "option_help", "option_flag"]

F = TypeVar("F", bound=Callable)

_ATTR_HELP = "signed change with a unit"


def option_help(attribute: BodyAttribute) -> str:
    """The flag's help: ``"Height, signed change with a unit (e.g. +5cm)."``."""
    example = f" (e.g. {attribute.example})" if attribute.example else ""
    return f"{attribute.label}, {_ATTR_HELP}{example}."


def option_flag(attribute: BodyAttribute) -> str:
    """``--name``, underscores as dashes (typer's own spelling of a parameter name)."""
    return "--" + attribute.name.replace("_", "-")


def attribute_options(registry: AttributeRegistry = DEFAULT, param: str = "attrs") -> Callable[[F], F]:
    """Decorator: replace the command's parameter ``param`` by one option per attribute of
    ``registry``; the function is called with ``param`` = ``{name: text or None}`` (all
    attributes, registry order). Raises ValueError when an attribute's name is already a
    parameter of the function."""
    def decorate(fn: F) -> F:
        sig = inspect.signature(fn)
        if param not in sig.parameters:
            raise ValueError(f"{fn.__name__} has no parameter {param!r} to replace")
        clash = [a.name for a in registry if a.name in sig.parameters]
        if clash:
            raise ValueError(f"{fn.__name__}: attribute options {', '.join(clash)} clash with its parameters")
        kind = sig.parameters[param].kind
        options = [inspect.Parameter(a.name, kind, annotation=Optional[str],
                                     default=typer.Option(None, option_flag(a), help=option_help(a)))
                   for a in registry]
        params = []
        for p in sig.parameters.values():
            params.extend(options if p.name == param else [p])
        new_sig = sig.replace(parameters=params)
        names = registry.names()

        @functools.wraps(fn)
        def command(*args, **kwargs):
            given = new_sig.bind_partial(*args, **kwargs).arguments
            attrs = {n: given.pop(n, None) for n in names}
            return fn(**given, **{param: attrs})

        command.__signature__ = new_sig
        # typer resolves annotations with typing.get_type_hints, which reads __annotations__.
        annotations = {k: v for k, v in fn.__annotations__.items() if k != param}
        annotations.update({a.name: Optional[str] for a in registry})
        command.__annotations__ = annotations
        return command
    return decorate
