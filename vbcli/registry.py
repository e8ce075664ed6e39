"""One shape for every extension point: beamformers, detectors and decoders.

A ``Registry`` holds ``Entry`` objects.  An entry declares its name, a one-line
summary and its options (``Option``: type, default, help); its implementation is
a *factory* named by import path (``"package.module:attribute"``), imported on
first use, so that listing a registry or building a command's options from it
(``vbeam track --help``) imports none of the libraries behind it.

``entry.build(**options)`` (or ``entry(**options)``) refuses an option the entry
does not declare, fills in the declared defaults, checks choices and ranges, and
calls the factory with every declared option as a keyword argument.  The
commands turn the declared options into click options
(``vbcli.commands._registry``), so a new beamformer, detector or decoder is
its module plus one entry in its registry (docs/extending.md).
"""

from __future__ import annotations

import difflib
import importlib
import math
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar

from vbcli.errors import UsageError

#: The option types: a flag, numbers, text, a file or directory path.
OPTION_TYPES = (bool, int, float, str, Path)


@dataclass(frozen=True)
class Option:
    """One keyword option of an entry's factory, as the command line offers it."""

    name: str  # the factory's keyword argument
    type: type = str  # bool (a flag), int, float, str, or Path
    default: Any = None  # None: not set (the factory decides, as its help says)
    help: str = ""
    flag: str = ""  # the command-line spelling; default --name-with-dashes
    metavar: str = ""
    choices: tuple[str, ...] = ()
    min: float | None = None
    max: float | None = None
    min_open: bool = False  # min itself excluded
    exists: bool = False  # Path: must exist
    dir_okay: bool = True  # Path: may be a directory
    file_okay: bool = True  # Path: may be a file

    def __post_init__(self) -> None:
        if self.type not in OPTION_TYPES:
            raise TypeError(f"option {self.name}: type {self.type!r} is not one of {OPTION_TYPES}")

    @property
    def cli(self) -> str:
        """The command-line flag, e.g. ``--marker-id``."""
        return self.flag or "--" + self.name.replace("_", "-")

    @property
    def key(self) -> str:
        """The flag without its dashes: how records (score files, sidecars) name the option."""
        return self.cli.lstrip("-")

    def usage(self) -> str:
        """``--angle DEG`` (``--kaldi`` for a flag): how the option is written."""
        if self.type is bool:
            return self.cli
        return f"{self.cli} {self.metavar or self.type.__name__.upper()}"

    def check(self, value: Any, owner: str) -> Any:
        """``value`` if it is one this option takes (the type the command line converts to);
        a ``UsageError`` naming the flag and ``owner`` otherwise."""
        if value is None or self.type is bool:
            return bool(value) if self.type is bool else value
        if self.choices and value not in self.choices:
            raise UsageError(f"{self.cli} {value!r} ({owner}): expected one of {', '.join(self.choices)}")
        if self.type in (int, float):
            number = float(value)
            low_bad = self.min is not None and (number < self.min or (self.min_open and number == self.min))
            high_bad = self.max is not None and number > self.max
            if not math.isfinite(number) or low_bad or high_bad:
                raise UsageError(f"{self.cli} {value!r} ({owner}): expected a number in {self.range_text()}")
        return value

    def range_text(self) -> str:
        low = "-inf" if self.min is None else f"{self.min:g}"
        high = "inf" if self.max is None else f"{self.max:g}"
        return f"{'(' if self.min_open or self.min is None else '['}{low}, {high}]"


@dataclass(frozen=True)
class Entry:
    """A registry entry: a name, a summary, the options and the factory that builds it."""

    name: str
    summary: str
    factory: str  # "package.module:attribute", imported on first use
    options: tuple[Option, ...] = ()
    kind: str = "entry"  # "beamformer", "detector", "decoder": set by the registry, for messages
    registry: Registry[Any] | None = field(default=None, repr=False, compare=False)  # set by the registry

    def __post_init__(self) -> None:
        names = [o.name for o in self.options]
        if len(set(names)) != len(names):
            raise ValueError(f"{self.name}: an option is declared twice: {names}")

    @property
    def label(self) -> str:
        """``the sign detector``: how messages name the entry."""
        return f"the {self.name} {self.kind}"

    def load(self) -> Callable[..., Any]:
        """The factory (its module imported now)."""
        return resolve_factory(self.factory)

    def option(self, name: str) -> Option | None:
        """The factory's option ``name``."""
        return next((o for o in self.options if o.name == name), None)

    @property
    def cli_options(self) -> tuple[Option, ...]:
        """The options a command offers for this entry: its factory's, and any that the caller
        consumes itself (a beamformer steered by an AOI timeline: where the timeline comes from)."""
        return self.options

    def offers(self, name: str) -> Option | None:
        return next((o for o in self.cli_options if o.name == name), None)

    def resolve(self, given: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Every declared option: its value in ``given`` (``None``: not given) or its default.

        A ``UsageError`` for an option the entry does not declare, or a value it does not take.
        """
        given = {k: v for k, v in (given or {}).items() if v is not None}
        if any(self.option(k) is None for k in given):
            if self.registry is not None:
                self.registry.refuse(self, given)
            _refuse_alone(self, given)
        return {o.name: o.check(given.get(o.name, o.default), self.label) for o in self.options}

    def build(self, **given: Any) -> Any:
        """``factory(**resolve(given))``: the entry built with its options."""
        return self.load()(**self.resolve(given))

    __call__ = build


E = TypeVar("E", bound=Entry)


class Registry(Mapping[str, E], Generic[E]):
    """Entries by name, in the order they were registered.

    ``kind`` names what the entries are (``"detector"``); ``selector`` is the command-line option
    that picks one (``"--detector"``), for messages and help.
    """

    def __init__(self, kind: str, selector: str, entries: Iterable[E] = ()) -> None:
        self.kind = kind
        self.selector = selector
        self._entries: dict[str, E] = {}
        for entry in entries:
            self.register(entry)

    def register(self, entry: E) -> E:
        """Add ``entry`` (a name already registered is refused: remove it first, ``unregister``)."""
        if entry.name in self._entries:
            raise ValueError(f"{self.kind} {entry.name!r} is registered already")
        for option in entry.cli_options:
            self._check_same_option(option, entry.name)
        object.__setattr__(entry, "kind", self.kind)
        object.__setattr__(entry, "registry", self)
        self._entries[entry.name] = entry
        return entry

    def unregister(self, name: str) -> E:
        return self._entries.pop(name)

    def __getitem__(self, name: str) -> E:
        return self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def entry(self, name: str) -> E:
        """The entry ``name``; a ``UsageError`` listing the names for an unknown one."""
        if name not in self._entries:
            raise UsageError(f"unknown {self.kind} {name!r}", hint=f"choose one of {', '.join(sorted(self))}")
        return self._entries[name]

    def options(self) -> list[tuple[Option, list[str]]]:
        """Every option of the entries, once per name (the first declaration), with the entries
        that take it."""
        merged: dict[str, tuple[Option, list[str]]] = {}
        for entry in self._entries.values():
            for option in entry.cli_options:
                merged.setdefault(option.name, (option, []))[1].append(entry.name)
        return list(merged.values())

    def taking(self, name: str) -> list[str]:
        """The entries that take the option ``name``."""
        return [e.name for e in self._entries.values() if e.offers(name) is not None]

    def refuse(self, entry: Entry, given: Mapping[str, Any]) -> None:
        """A ``UsageError`` when ``given`` (not-None values) holds an option ``entry`` does not take,
        with a hint naming the entries that do (the nearest first)."""
        unknown = [k for k, v in given.items() if v is not None and entry.offers(k) is None]
        if not unknown:
            return
        takers = self.taking(unknown[0])
        if not takers:
            _refuse_alone(entry, given)
        nearest = (difflib.get_close_matches(entry.name, takers, n=1, cutoff=0) or takers)[0]
        option = self[nearest].offers(unknown[0])
        assert option is not None  # nearest takes it
        raise UsageError(
            f"option {option.cli} does not apply to {entry.label}",
            hint=f"{option.cli} applies to {_names(takers)}: e.g. {self.selector} {nearest} {option.usage()}",
        )

    def _check_same_option(self, option: Option, owner: str) -> None:
        """Entries may share an option name only as one command-line option (same flag and type)."""
        for first, users in self.options():
            if first.name == option.name and (first.cli, first.type, first.choices) != (
                    option.cli, option.type, option.choices):
                raise ValueError(
                    f"{self.kind} {owner}: option {option.name!r} is {option.cli} {option.type.__name__} "
                    f"{option.choices}, but {', '.join(users)} declare {first.cli} {first.type.__name__} "
                    f"{first.choices}: give it another name"
                )


def _refuse_alone(entry: Entry, given: Mapping[str, Any]) -> None:
    unknown = [k for k, v in given.items() if v is not None and entry.offers(k) is None]
    unknown = unknown or [k for k, v in given.items() if v is not None and entry.option(k) is None]
    raise UsageError(
        f"option(s) {', '.join(_flag(k) for k in unknown)} do not apply to {entry.label}",
        hint=f"{entry.label} takes: {', '.join(o.cli for o in entry.cli_options) or 'no options'}",
    )


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _names(names: list[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def resolve_factory(path: str) -> Callable[..., Any]:
    module, _, attribute = path.partition(":")
    if not module or not attribute:
        raise ValueError(f"factory {path!r}: expected 'package.module:attribute'")
    factory: Callable[..., Any] = getattr(importlib.import_module(module), attribute)
    return factory

