"""Command-line flags generated from dataclass configs, so a field's name, type, default and
help are written once (in the dataclass) and the ``collab`` CLI cannot drift from them.

Each field becomes one flag: ``episodes_per_task`` -> ``--episodes-per-task``; the type gives
the parser (``int``, ``float``, ``str``, ``X | None``, ``list[X]`` -> ``nargs="+"``,
``Literal[...]`` -> choices, ``bool`` -> ``--flag / --no-flag``); the help comes from the
field's metadata (``option(default, "help", ...)``). A field whose type is a dataclass adds
that dataclass's fields as flags of their own (flat names: ``RunConfig.env.image_size`` is
``--image-size``; two fields with one flag name are an error). A field without a default is a
positional argument.

Flags that are not given are left out of the parsed namespace (``argparse.SUPPRESS``), so
`build` takes every default from the dataclass itself (or from the caller's ``defaults``).

draccus (which LeRobot uses) was the other choice; it spells flags ``--episodes_per_task``
and ``--env.image_size``, which would break the flags the README and the scripts use.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, Literal

_MISSING = dataclasses.MISSING


def option(
    default: Any = _MISSING,
    help: str = "",
    *,
    default_factory: Any = _MISSING,
    flag: str | None = None,
    metavar: str | None = None,
    choices: Iterable[Any] | None = None,
    cli: bool = True,
) -> Any:
    """A dataclass field with command-line metadata.

    ``flag`` overrides the flag's name (without ``--``; for a bool, the name of its positive
    form: ``flag="images"`` gives ``--images / --no-images``); ``cli=False`` keeps the field
    off the command line (dicts, callables)."""
    meta = {"help": help, "flag": flag, "metavar": metavar, "choices": tuple(choices) if choices else None, "cli": cli}
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class _Arg:
    path: tuple[str, ...]  # field names from the root dataclass, e.g. ("env", "image_size")
    flag: str  # "--image-size" (or the positional's name)


def _flag_name(f: dataclasses.Field) -> str:
    return f.metadata.get("flag") or f.name.replace("_", "-")


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = len(args) < len(typing.get_args(tp))
        simple = [a for a in args if a in (str, int, float, bool) or typing.get_origin(a) in (list, Literal)]
        if len(args) == 1:
            return args[0], optional
        if simple:  # e.g. `str | Callable[[], Any] | None`: the command line gives the str
            return simple[0], optional
        raise TypeError(f"no command-line form for {tp!r}")
    return tp, False


def _scalar(tp: Any) -> tuple[Any, tuple | None]:
    """(argparse type, choices) for a scalar annotation."""
    if typing.get_origin(tp) is Literal:
        values = typing.get_args(tp)
        kinds = {type(v) for v in values}
        if len(kinds) != 1:
            raise TypeError(f"Literal with mixed types: {tp!r}")
        return kinds.pop(), values
    if tp in (str, int, float):
        return tp, None
    raise TypeError(f"no command-line form for {tp!r}")


def _describe_default(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, (list, tuple)):
        return " ".join(map(str, value)) or "none"
    return str(value)


def _field_default(f: dataclasses.Field) -> Any:
    if f.default is not _MISSING:
        return f.default
    if f.default_factory is not _MISSING:
        return f.default_factory()
    return _MISSING


def add_dataclass_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    exclude: Iterable[str] = (),
    defaults: Mapping[str, Any] | None = None,
    _path: tuple[str, ...] = (),
    _seen: dict[str, tuple[str, ...]] | None = None,
) -> list[_Arg]:
    """Adds a flag for every field of the dataclass ``cls`` (recursing into dataclass
    fields) and returns what `build` needs. ``exclude`` and ``defaults`` name fields by
    their dotted path from ``cls`` (``"env.render"``); ``defaults`` replaces the
    dataclass's default for this parser (shown in --help, used by `build`)."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    exclude = set(exclude)
    defaults = dict(defaults or {})
    seen = {} if _seen is None else _seen
    hints = typing.get_type_hints(cls, include_extras=False)
    out: list[_Arg] = []
    for f in dataclasses.fields(cls):
        path = (*_path, f.name)
        dotted = ".".join(path)
        if dotted in exclude or not f.metadata.get("cli", True) or not f.init:
            continue
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            group = parser.add_argument_group(f"{dotted} ({tp.__name__})")
            out += add_dataclass_arguments(group, tp, exclude=exclude, defaults=defaults, _path=path, _seen=seen)
            continue
        name = _flag_name(f)
        if name in seen:
            raise ValueError(f"flag --{name} of {dotted} clashes with {'.'.join(seen[name])}")
        seen[name] = path
        default = defaults.get(dotted, _field_default(f))
        help_ = f.metadata.get("help", "")
        metavar = f.metadata.get("metavar") or f.name.upper()
        inner, _optional = _unwrap_optional(tp)
        kw: dict[str, Any] = {"default": argparse.SUPPRESS, "dest": dotted}
        if default is _MISSING:  # positional
            kw.pop("default")
            kw.pop("dest")
            if typing.get_origin(inner) is list:
                item, choices = _scalar(typing.get_args(inner)[0])
                kw.update(nargs="+", type=item)
            else:
                item, choices = _scalar(inner)
                kw.update(type=item)
            parser.add_argument(dotted, help=help_, **kw)
            out.append(_Arg(path, dotted))
            continue
        suffix = "" if "(default" in help_ else f" (default: {_describe_default(default)})"
        if inner is bool:
            kw.update(action=argparse.BooleanOptionalAction)
        elif typing.get_origin(inner) is list:
            item, choices = _scalar(typing.get_args(inner)[0])
            kw.update(nargs="+", type=item)
            if choices:
                kw["choices"] = choices
        else:
            item, choices = _scalar(inner)
            kw.update(type=item)
            choices = f.metadata.get("choices") or choices
            if choices:
                kw["choices"] = choices
        if inner is not bool and not kw.get("choices"):
            kw["metavar"] = metavar
        parser.add_argument(f"--{name}", help=(help_ + suffix).strip(), **kw)
        out.append(_Arg(path, f"--{name}"))
    return out


def given(ns: argparse.Namespace, args: Iterable[_Arg]) -> dict[str, Any]:
    """The values given on the command line, by dotted field path."""
    d = vars(ns)
    return {".".join(a.path): d[".".join(a.path)] for a in args if ".".join(a.path) in d}


def build(cls: type, values: Mapping[str, Any], *, defaults: Mapping[str, Any] | None = None, **fixed: Any):
    """``cls(...)`` from dotted-path values (``{"env.image_size": 32, "salt": 1}``): what was
    given, else ``defaults``, else the dataclass's own default. ``fixed`` are top-level
    field values that the command sets itself (they win)."""
    merged = {**(defaults or {}), **values}
    return _build(cls, merged, (), fixed)


def _build(cls: type, values: Mapping[str, Any], path: tuple[str, ...], fixed: Mapping[str, Any]):
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        p = (*path, f.name)
        dotted = ".".join(p)
        if not path and f.name in fixed:
            kwargs[f.name] = fixed[f.name]
        elif dataclasses.is_dataclass(hints[f.name]):
            kwargs[f.name] = _build(hints[f.name], values, p, {})
        elif dotted in values:
            kwargs[f.name] = values[dotted]
    unknown = set(fixed) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise TypeError(f"{cls.__name__} has no fields {sorted(unknown)}")
    return cls(**kwargs)


__all__ = ["add_dataclass_arguments", "build", "given", "option"]
