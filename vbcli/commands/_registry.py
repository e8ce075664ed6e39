"""Click options built from a registry (``vbcli.registry``): one per option name of its entries.

``registry_options(REGISTRY)`` adds them to a command: each option's help names
the entries that take it (and their defaults); ``registry_epilog(REGISTRY)`` is
the ``--help`` section listing every entry with its summary and options.  The
command's function receives them as keyword arguments and passes
``given_options(REGISTRY, kwargs)`` on to the library, which refuses an option
the chosen entry does not take (``Registry.refuse``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from vbcli.commands.options import finite
from vbcli.registry import Option, Registry

F = TypeVar("F", bound=Callable[..., Any])


def _click_type(option: Option) -> Any:
    if option.choices:
        return click.Choice(option.choices)
    if option.type is int:
        if option.min is None and option.max is None:
            return int
        return click.IntRange(min=None if option.min is None else int(option.min),
                              max=None if option.max is None else int(option.max))
    if option.type is float:
        return finite(option.min, option.max, min_open=option.min_open)
    if option.type is Path:
        return click.Path(exists=option.exists, dir_okay=option.dir_okay, file_okay=option.file_okay)
    return str


def _declarations(registry: Registry[Any], name: str) -> list[tuple[str, Option]]:
    return [(entry, option) for entry in registry.taking(name)
            if (option := registry[entry].offers(name)) is not None]


def _default_text(option: Option) -> str:
    return "on" if option.default is True else f"{option.default:g}" if isinstance(option.default, float) \
        else str(option.default)


def option_help(registry: Registry[Any], name: str) -> str:
    """``ds, ref: the steering angle ...; [default: 0]``: what each entry taking ``name`` says of it."""
    declared = _declarations(registry, name)
    helps: dict[str, list[str]] = {}
    for entry, option in declared:
        helps.setdefault(option.help, []).append(entry)
    everyone = len(declared) == len(registry)
    if everyone and len(helps) == 1:
        text = next(iter(helps)).rstrip(".") + "."
        text = text[:1].upper() + text[1:]
    else:
        text = "; ".join(f"{', '.join(users)}: {help_.rstrip('.')}" for help_, users in helps.items()) + "."
    defaults = {entry: option.default for entry, option in declared
                if option.default is not None and option.type is not bool}
    if defaults:
        options = dict(declared)
        values = {_default_text(options[e]) for e in defaults}
        if len(values) == 1 and len(defaults) == len(declared):
            text += f"  [default: {values.pop()}]"
        else:
            text += "  [default: " + ", ".join(f"{e} {_default_text(options[e])}" for e in defaults) + "]"
    return text


def registry_options(registry: Registry[Any]) -> Callable[[F], F]:
    """One click option for every option name of the registry's entries (``None``: not given)."""
    def decorate(func: F) -> F:
        for option, _users in reversed(registry.options()):
            kwargs: dict[str, Any] = {"help": option_help(registry, option.name), "default": None}
            if option.type is bool:
                kwargs.update(is_flag=True, default=False)
            else:
                kwargs.update(type=_click_type(option))
                if option.metavar:
                    kwargs["metavar"] = option.metavar
            func = click.option(option.cli, option.name, **kwargs)(func)
        return func
    return decorate


def given_options(registry: Registry[Any], kwargs: dict[str, Any]) -> dict[str, Any]:
    """Take the registry's options out of a command's ``kwargs``: those given (a flag: set), by name."""
    names = [option.name for option, _ in registry.options()]
    values = {name: kwargs.pop(name) for name in names if name in kwargs}
    return {k: v for k, v in values.items() if v is not None and v is not False}


def given_paths(registry: Registry[Any], given: dict[str, Any]) -> list[str]:
    """The values of the path options in ``given``: inputs of the command (``guard_outputs``)."""
    paths = {option.name for option, _ in registry.options() if option.type is Path}
    return [str(v) for k, v in given.items() if k in paths]


def registry_epilog(registry: Registry[Any], title: str) -> str:
    """The ``--help`` section listing the entries: name, summary and the options each takes."""
    width = max(len(name) for name in registry) + 2
    lines = ["\b", f"{title} ({registry.selector} NAME; the options each takes):"]
    for name, entry in registry.items():
        lines.append(f"  {name:<{width}}{entry.summary}")
        options = ", ".join(option.cli for option in entry.cli_options)
        if options:
            lines.append(f"  {'':<{width}}options: {options}")
    return "\n".join(lines)
