"""Dataclass configs on the command line: a flag per field, in one syntax for every command.

Every command that takes a typed config (``drwkv.train``, ``drwkv.lifelong``, ``drwkv.sweep``,
``drwkv.experts``) builds its flags here, so a setting is written the same way everywhere:

- a scalar takes one value: ``--updates 500``;
- a boolean is ``--x`` or ``--no-x`` and takes no value;
- a tuple takes one comma-separated list: ``--tasks 0,1,2``; ``--target-returns ""`` is the empty one;
- a field named in ``positional`` is a positional argument; another field without a default is a required flag.

With ``several=True`` (the sweep) every flag takes one or more values, each in that syntax:
``--kind dt drwkv6``, ``--tasks 0,1 2,3`` (two task orders), ``--state-carry --no-state-carry`` (both).

A flag's help line is the comment on its field in the dataclass source (or the comment block just above
it), followed by the command's default. ``parse_config`` layers defaults < ``--preset`` < ``--config
FILE.json`` < flags.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import io
import json
import sys
import textwrap
import tokenize
import typing
from pathlib import Path
from typing import Any, Callable

REQUIRED = object()  # the default of a field that has none


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def field_hints(config_cls: type) -> dict[str, Any]:
    """Each field's resolved type annotation, in field order."""
    hints = typing.get_type_hints(config_cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(config_cls)}


def _comments_of(klass: type) -> dict[str, str]:
    """The comment of every annotated name in one class's own source (trailing, else the block above)."""
    try:
        source = textwrap.dedent(inspect.getsource(klass))
    except (OSError, TypeError):  # no source (a frozen or generated class): the flags get no help text
        return {}
    lines = {tok.start[0]: tok.string.lstrip("#").strip()
             for tok in tokenize.generate_tokens(io.StringIO(source).readline) if tok.type == tokenize.COMMENT}
    code_lines = {n for n, text in enumerate(source.splitlines(), 1)
                  if text.strip() and not text.strip().startswith("#")}
    body = next(node for node in ast.parse(source).body if isinstance(node, ast.ClassDef)).body
    comments = {}
    for node in body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        text = " ".join(lines[n] for n in range(node.lineno, node.end_lineno + 1) if n in lines)
        if not text:
            above, n = [], node.lineno - 1
            while n in lines and n not in code_lines and not lines[n].startswith("---"):
                above.insert(0, lines[n])
                n -= 1
            text = " ".join(above)
        comments[node.target.id] = text
    return comments


def field_comments(config_cls: type) -> dict[str, str]:
    """The comment of every field of ``config_cls``, from the class that declares it (or redeclares it)."""
    comments: dict[str, str] = {}
    for klass in reversed(config_cls.__mro__):
        if dataclasses.is_dataclass(klass):
            comments.update({k: v for k, v in _comments_of(klass).items() if v})
    return {f.name: comments.get(f.name, "") for f in dataclasses.fields(config_cls)}


def declaring_class(config_cls: type, name: str) -> type:
    """The first class in the hierarchy that annotates ``name`` (a part, or the command itself)."""
    return next(k for k in reversed(config_cls.__mro__) if name in k.__dict__.get("__annotations__", {}))


def _default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return REQUIRED


def format_value(value: Any) -> str:
    """A value as it is written on the command line."""
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value)) if value else '""'
    return str(value)


def _item_type(hint: Any) -> type:
    args = [a for a in typing.get_args(hint) if a is not type(None) and a is not Ellipsis]
    return args[0] if args else (float if typing.get_origin(hint) is tuple else hint)


def comma_list(item: type) -> Callable[[str], tuple]:
    """Parses ``"1,2,3"`` into a tuple of ``item`` (an empty string is the empty tuple)."""
    def parse(text: str) -> tuple:
        return tuple(item(part.strip()) for part in text.split(",")) if text.strip() else ()

    parse.__name__ = f"comma-separated {item.__name__} list"
    return parse


class _AppendOnce(argparse.Action):
    """``--x`` / ``--no-x`` in a sweep: each adds its value to the field's list of values (once)."""

    def __init__(self, option_strings, dest, const=None, **kwargs):
        super().__init__(option_strings, dest, nargs=0, const=const, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        current = list(getattr(namespace, self.dest, None) or [])
        if self.const not in current:
            current.append(self.const)
        setattr(namespace, self.dest, current)


def _help(comment: str, default: Any, several: bool) -> str:
    text = comment.rstrip(".")
    if default is not REQUIRED:
        text += f" (default: {format_value(default)})"
    if several:
        text += "; one or more values"
    return text.replace("%", "%%").strip()


def add_field_flags(parser, config_cls: type, *, several: bool = False, skip: frozenset[str] = frozenset(),
                    positional: tuple[str, ...] = (), dest_prefix: str = "", groups: bool = True) -> None:
    """A flag per field of ``config_cls`` on ``parser`` (an ArgumentParser or a subparser), grouped by the
    part that declares it (``groups``). Parsed values are stored under ``dest_prefix + name``, and only when
    given: the config's own defaults apply otherwise."""
    comments, hints = field_comments(config_cls), field_hints(config_cls)
    sections: dict[type, Any] = {}
    for f in dataclasses.fields(config_cls):
        if f.name in skip:
            continue
        owner = declaring_class(config_cls, f.name)
        if owner not in sections:
            sections[owner] = parser.add_argument_group(*_group_title(owner)) if groups else parser
        _add_flag(sections[owner], f, hints[f.name], comments[f.name], several, dest_prefix + f.name,
                  f.name in positional)


def _group_title(part: type) -> tuple[str, str | None]:
    """A part's docstring "Title: what it holds." as an argument group's title and description."""
    first = ((part.__doc__ or "").strip().splitlines() or [part.__name__])[0]
    title, _, description = first.partition(": ")
    return title, description.strip() or None


def _add_flag(group, field: dataclasses.Field, hint: Any, comment: str, several: bool, dest: str,
              positional: bool) -> None:
    default, name = _default(field), field.name
    help_text = _help(comment, default, several)
    origin = typing.get_origin(hint)
    required = {"required": True} if default is REQUIRED else {}
    if positional:
        group.add_argument(dest, metavar=name.upper(), type=_item_type(hint), nargs="+" if several else None,
                           help=help_text)
    elif hint is bool:
        if several:
            both = f"; {flag(name)}, --no-{flag(name)[2:]} or both"
            group.add_argument(flag(name), dest=dest, action=_AppendOnce, const=True, default=argparse.SUPPRESS,
                               help=_help(comment, default, False) + both)
            group.add_argument("--no-" + flag(name)[2:], dest=dest, action=_AppendOnce, const=False,
                               default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        else:
            group.add_argument(flag(name), dest=dest, action=argparse.BooleanOptionalAction,
                               default=argparse.SUPPRESS, help=help_text)
    elif origin is tuple:
        item = _item_type(hint)
        group.add_argument(flag(name), dest=dest, type=comma_list(item), nargs="+" if several else None,
                           default=argparse.SUPPRESS, metavar=f"{item.__name__.upper()},...", help=help_text,
                           **required)
    else:
        item = _item_type(hint)
        group.add_argument(flag(name), dest=dest, type=item, nargs="+" if several else None,
                           default=argparse.SUPPRESS, metavar=item.__name__.upper(), help=help_text, **required)


def build_parser(config_cls: type, presets: dict[str, dict[str, Any]], description: str = "",
                 prog: str | None = None) -> argparse.ArgumentParser:
    """A command's parser: ``--preset``, ``--config FILE.json`` and a flag per field of ``config_cls``."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--preset", choices=sorted(presets), default=next(iter(presets)),
                        help="named settings applied before --config and the flags (default: %(default)s)")
    parser.add_argument("--config", type=Path, help=f"JSON file of {config_cls.__name__} fields")
    add_field_flags(parser, config_cls)
    return parser


def load_config_file(path: Path, config_cls: type) -> dict[str, Any]:
    """The settings in a JSON file: an object of ``config_cls`` field names (lists for tuples)."""
    try:
        values = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"config file {path} does not exist") from None
    except IsADirectoryError:
        raise ValueError(f"config file {path} is a directory, not a JSON file") from None
    except json.JSONDecodeError as error:
        raise ValueError(f"config file {path} is not valid JSON: {error}") from None
    if not isinstance(values, dict):
        raise ValueError(f"config file {path} must hold a JSON object of {config_cls.__name__} fields")
    known = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"config file {path}: unknown settings {unknown}; known: {sorted(known)}")
    return values


def parse_config(config_cls: type, presets: dict[str, dict[str, Any]], argv: list[str] | None = None,
                 description: str = "", prog: str | None = None):
    """The config ``argv`` describes: defaults < preset < config file < flags."""
    parser = build_parser(config_cls, presets, description, prog)
    namespace, extra = parser.parse_known_args(argv)
    if extra:
        tuples = {flag(n) for n, h in field_hints(config_cls).items() if typing.get_origin(h) is tuple}
        given = [word for word in (sys.argv[1:] if argv is None else argv) if word in tuples]
        parser.error(f"unrecognized arguments: {' '.join(extra)}" + (
            f" ({given[0]} takes one comma-separated list, e.g. {given[0]} 1,2,3)" if given else ""))
    args = vars(namespace)
    values: dict[str, Any] = dict(presets[args.pop("preset")])
    config_file = args.pop("config", None)
    if config_file is not None:
        values.update(load_config_file(config_file, config_cls))
    values.update(args)
    return config_cls(**values)
