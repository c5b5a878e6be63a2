"""Typed YAML config loading: dataclass schemas, validated on load, errors that name file and key.

A schema is a (possibly nested) frozen dataclass whose fields have defaults. ``load_section``
turns a mapping into that dataclass, checking every key and type, and raises :class:`ConfigError`
with ``file: key: expected ..., got ...`` on the first problem. Unknown keys are errors too
(a typo must never silently fall back to a default). A duplicate key anywhere in a file and an
empty file are errors as well (YAML itself would keep the last value / read "nothing").
A ``validate()`` message that starts with one of the section's field names is reported against
that key (``nmpc.rate_hz: must be ...``).

A file may start from another: a top-level ``extends: <path relative to this file>`` reads the
base first (itself possibly extending a third), then merges this file's sections over it key by
key (:func:`read_yaml_layers`, :func:`merge_sections`, :func:`load_layered`; the NMPC profile
files and the simulator's ``--nmpc`` use it).
"""
from __future__ import annotations

import dataclasses
import re
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A config problem: names the file, the key and what was expected."""

    def __init__(self, file: str | Path | None, key: str, message: str) -> None:
        self.file = str(file) if file is not None else "<config>"
        self.key = key
        self.message = message
        super().__init__(f"{self.file}: {key or '<root>'}: {message}")


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping; ConfigError if unreadable, malformed or not a mapping."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ConfigError(p, "", f"cannot read file ({e.strerror or e})") from None
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        if root is not None:
            _check_duplicates(root, p, "")
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(p, "", f"invalid YAML{where}") from None
    if data is None:
        raise ConfigError(p, "", "empty file (expected a mapping of sections)")
    if not isinstance(data, dict):
        raise ConfigError(p, "", f"expected a mapping at top level, got {type(data).__name__}")
    return data


EXTENDS = "extends"


def read_yaml_layers(path: str | Path) -> list[tuple[Path, dict[str, Any]]]:
    """``path`` and the files it ``extends:``, recursively: (file, mapping without ``extends``)
    with the first base first and ``path`` last. ConfigError naming the file and ``extends`` on
    a value that is not a path string, a base that does not exist and a cycle."""
    layers: list[tuple[Path, dict[str, Any]]] = []
    chain: list[Path] = []  # resolved, to see a file named two ways as the same file
    p = Path(path)
    while True:
        data = read_yaml(p)
        chain.append(p.resolve())
        base = data.pop(EXTENDS, None)
        layers.append((p, data))
        if base is None:
            return layers[::-1]
        if not isinstance(base, str) or not base.strip():
            raise ConfigError(p, EXTENDS, f"expected the path of a base file (a string, relative to "
                              f"this file's directory), got {base!r}")
        nxt = p.parent / base
        if nxt.resolve() in chain:
            names = " -> ".join(str(c) for c in (*chain, nxt.resolve()))
            raise ConfigError(p, EXTENDS, f"expected a base that does not extend this file again, "
                              f"got a cycle: {names}")
        if not nxt.is_file():
            raise ConfigError(p, EXTENDS, f"expected an existing file (relative to {p.parent}), "
                              f"{nxt} is not one")
        p = nxt


def merge_mappings(base: dict[str, Any], over: dict[str, Any],
                   depth: int | None = None) -> dict[str, Any]:
    """``over``'s keys over ``base``'s: a key that is a mapping in both is merged the same way,
    down to ``depth`` levels of mappings (None: all the way); anything else (a scalar, a list,
    a mapping over a non-mapping) is replaced. Neither argument is changed."""
    out = dict(base)
    for k, v in over.items():
        old = out.get(k)
        if isinstance(old, dict) and isinstance(v, dict) and (depth is None or depth > 1):
            out[k] = merge_mappings(old, v, None if depth is None else depth - 1)
        else:
            out[k] = v
    return out


def merge_sections(layers: list[dict[str, Any]]) -> dict[str, Any]:
    """Later mappings over earlier ones, section by section: a section that is a mapping in both
    gets the later keys over the earlier ones (one level: a list is replaced whole); anything
    else (a scalar key, a section that is not a mapping) is replaced."""
    out: dict[str, Any] = {}
    for data in layers:
        out = merge_mappings(out, data, depth=2)
    return out


def key_origin(layers: list[tuple[Path, dict[str, Any]]], key: str) -> Path:
    """The file of ``layers`` whose value of ``key`` (``nmpc.w_input[1]``, ``nmpc``) the merge
    keeps: the last that gives it; the last file if none does."""
    parts = re.sub(r"\[\d+\]", "", key).split(".") if key else []
    for file, data in reversed(layers):
        node: Any = data
        for part in parts:
            if not (isinstance(node, dict) and part in node):
                break
            node = node[part]
        else:
            return file
    return layers[-1][0]


def load_layered(cls: type[T], layers: list[tuple[Path, dict[str, Any]]], section: str) -> T:
    """:func:`load_section` of ``section`` of the merged ``layers`` (see :func:`read_yaml_layers`).
    A ConfigError names the file the offending key came from, so a bad value of a base file is
    reported against the base, not against each file that extends it."""
    merged = merge_sections([d for _, d in layers]).get(section)
    top = layers[-1][0]
    try:
        if merged is not None and not isinstance(merged, dict):
            raise ConfigError(top, section, f"expected a mapping, got {merged!r}")
        return load_section(cls, merged, file=top, prefix=section)
    except ConfigError as e:
        src = key_origin(layers, e.key)
        if src == top:
            raise
        raise ConfigError(src, e.key, f"{e.message} (read through the extends of {top})") from None


def _check_duplicates(node: yaml.Node, file: Path, path: str) -> None:
    """ConfigError on the first key given twice in one mapping (YAML would keep the last)."""
    if isinstance(node, yaml.MappingNode):
        seen: dict[Any, int] = {}
        for k, v in node.value:
            name = k.value if isinstance(k, yaml.ScalarNode) else str(k)
            key = f"{path}.{name}" if path else str(name)
            if name in seen:
                raise ConfigError(file, key, f"duplicate key (lines {seen[name] + 1} and "
                                  f"{k.start_mark.line + 1}); give each key once")
            seen[name] = k.start_mark.line
            _check_duplicates(v, file, key)
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            _check_duplicates(v, file, f"{path}[{i}]")


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin in (tuple, list):
        args = get_args(tp)
        return f"a list of {_type_name(args[0])}" if args else "a list"
    if tp is type(None):
        return "null"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return getattr(tp, "__name__", str(tp))


def _convert(tp: Any, value: Any, file: Any, key: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(file, key, f"expected a mapping, got {value!r}")
        return load_section(tp, value, file=file, prefix=key)
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(file, key, f"expected {_type_name(tp)}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, file, key)
            except ConfigError:
                continue
        raise ConfigError(file, key, f"expected {_type_name(tp)}, got {value!r}")
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(file, key, f"expected {_type_name(tp)}, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, file, f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(file, key, f"expected a list of {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, file, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(file, key, f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(file, key, f"expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(file, key, f"expected a number, got {value!r}")
        v = float(value)
        if v != v or v in (float("inf"), float("-inf")):
            raise ConfigError(file, key, f"expected a finite number, got {value!r}")
        return v
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(file, key, f"expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {key}")


def load_section(cls: type[T], data: dict[str, Any] | None, file: Any = None, prefix: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; missing keys take the field default.

    After construction, ``cls.validate()`` (if defined) may raise ValueError for cross-field
    checks; its message is reported against the section key.
    """
    data = data or {}
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in data:
        if k not in fields:
            where = f"{prefix}.{k}" if prefix else str(k)
            raise ConfigError(file, where, "unknown key (expected one of " + ", ".join(fields) + ")")
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], file, key)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(file, key, f"missing required key (expected {_type_name(hints[name])})")
    try:
        obj = cls(**kwargs)
        validate = getattr(obj, "validate", None)
        if callable(validate):
            validate()
    except ValueError as e:
        if isinstance(e, ConfigError):
            raise
        msg = str(e)
        m = re.match(r"(\w+) (.+)", msg, re.S)
        if m and m.group(1) in fields:  # "rate_hz must be > 0" -> key prefix.rate_hz
            key = f"{prefix}.{m.group(1)}" if prefix else m.group(1)
            raise ConfigError(file, key, m.group(2)) from None
        raise ConfigError(file, prefix, msg) from None
    return obj


def load_file(cls: type[T], path: str | Path) -> T:
    return load_section(cls, read_yaml(path), file=path)


def to_plain(obj: Any) -> Any:
    """Dataclass -> plain dict/list tree (for YAML dumps and metadata)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    return obj
