"""One declaration per config field: its default, help, bounds and choices, from which the
command line's flags, their parsing and the config's own validation all come.

    num_steps: int = field(32, "rollout length per env and iteration", low=1)

`add_flags(parser, Config)` adds `--num-steps` (type from the annotation, default None so that
a preset fills in what the command line leaves out); `given(args, Config)` is the fields the
command line set; `check(config)` raises ValueError naming the field and its flag where a value
is out of bounds, so the library refuses what the command line refuses.

Chosen over tyro, simple-parsing and ml_collections' config flags (all three would read these
dataclasses): they name flags after the nesting (`--train.num-steps`) or want every default
on the command line, while this project's flags predate them, a preset must fill in what is
not given (a None default), and the CLI and the library must share one validation; forty lines
of argparse do that without a dependency.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are one line on stderr ('prog: error: ...', exit 2), no usage wall."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def field(default, help: str, *, low=None, high=None, low_open: bool = False,
          high_open: bool = False, choices=None, flag: str | None = None):
    """A dataclass field with its help, bounds (low/high, inclusive unless *_open; None on an
    optional field is always allowed), choices and flag name (default --<name-with-dashes>)."""
    meta = {"help": help, "low": low, "high": high, "low_open": low_open, "high_open": high_open,
            "choices": tuple(choices) if choices is not None else None, "flag": flag}
    if isinstance(default, (list, dict, set)):
        raise TypeError("use a tuple or a frozen value as a field default")
    return dataclasses.field(default=default, metadata={"cli": meta})


def declared(cls) -> list[dataclasses.Field]:
    """The fields of `cls` declared with field() (those that have a flag)."""
    return [f for f in dataclasses.fields(cls) if "cli" in f.metadata]


def flag_of(f: dataclasses.Field) -> str:
    return f.metadata["cli"]["flag"] or "--" + f.name.replace("_", "-")


def _kind(cls, f: dataclasses.Field):
    """(base type, element type or None, tuple length or None) of a field's annotation."""
    hint = typing.get_type_hints(cls)[f.name]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        hint = args[0]
        args = list(typing.get_args(hint))
    if typing.get_origin(hint) is tuple:
        element = args[0]
        return tuple, element, None if len(args) == 2 and args[1] is Ellipsis else len(args)
    return hint, None, None


def _sequence(element, length, flag):
    def parse(text: str):
        try:
            values = tuple(element(t) for t in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} takes comma-separated {element.__name__}s, "
                                             f"got {text!r}") from None
        if length is not None and len(values) != length:
            raise argparse.ArgumentTypeError(f"{flag} takes {length} comma-separated numbers, "
                                             f"got {text!r}")
        return values
    return parse


def add_flags(parser: argparse.ArgumentParser, cls, exclude=()) -> None:
    """One flag per field() of `cls` (but `exclude`), default None: the preset's value."""
    for f in declared(cls):
        if f.name in exclude:
            continue
        meta, flag = f.metadata["cli"], flag_of(f)
        base, element, length = _kind(cls, f)
        shown = "" if f.default is None else f" (dataclass default {f.default!r})"
        kwargs = {"default": None, "dest": f.name, "help": meta["help"] + shown}
        if base is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif base is tuple:
            kwargs["type"] = _sequence(element, length, flag)
        else:
            kwargs["type"] = base
            if meta["choices"]:
                kwargs["choices"] = meta["choices"]
        parser.add_argument(flag, **kwargs)


def given(args: argparse.Namespace, cls, exclude=()) -> dict:
    """The fields of `cls` the command line set (not None)."""
    return {f.name: getattr(args, f.name) for f in declared(cls)
            if f.name not in exclude and getattr(args, f.name, None) is not None}


def check(config) -> None:
    """ValueError, naming the field and its flag, for the first value out of its bounds."""
    for f in declared(type(config)):
        meta, value = f.metadata["cli"], getattr(config, f.name)
        if value is None:
            continue
        name = f"{f.name} ({flag_of(f)})"
        if meta["choices"] and value not in meta["choices"]:
            raise ValueError(f"{name} must be one of {meta['choices']}, got {value!r}")
        for v in (value if isinstance(value, tuple) else (value,)):
            low, high = meta["low"], meta["high"]
            if low is not None and (v <= low if meta["low_open"] else v < low):
                raise ValueError(f"{name} must be {'above' if meta['low_open'] else 'at least'} "
                                 f"{low}, got {value!r}")
            if high is not None and (v >= high if meta["high_open"] else v > high):
                raise ValueError(f"{name} must be {'below' if meta['high_open'] else 'at most'} "
                                 f"{high}, got {value!r}")
