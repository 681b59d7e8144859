"""Validated loading of YAML mappings into frozen dataclass trees.

One loader serves the gateway config, the plant parameters and the scenarios: a field's
type annotation gives the expected type, `dataclasses.field(metadata={"min": .., "max": ..,
"choices": ..})` gives its range, and every error names the file, the dotted key and what was
expected, so that start-up can end with one clear line.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file is unreadable, has an unknown key, a wrong type or a bad value."""

    kind = "config error"
    """What the command line prints before the message."""

    def __init__(self, source: str, key: str, expected: str, got: object = None) -> None:
        self.source, self.key, self.expected = source, key, expected
        where = f"{source}: " + (f"key '{key}': " if key else "")
        tail = "" if got is None else f", got {got!r}"
        super().__init__(f"{where}expected {expected}{tail}")


class _DuplicateKey(yaml.YAMLError):
    def __init__(self, key: object, line: int) -> None:
        super().__init__(f"duplicate key {key!r}")
        self.key, self.line = key, line


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (YAML keeps the last)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[object] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if isinstance(key, list | dict):
                continue  # unhashable: left to the loader's own error
            if key in seen:
                raise _DuplicateKey(key, key_node.start_mark.line + 1)
            seen.add(key)
        mapping: dict[Any, Any] = super().construct_mapping(node, deep=deep)
        return mapping


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file, turning I/O, encoding and syntax errors and a duplicate key into
    ConfigError."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "", f"a readable file ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(str(path), "", f"a UTF-8 text file (byte {exc.start} is not "
                          "UTF-8: a binary file?)") from exc
    try:
        return yaml.load(text, Loader=_StrictLoader)
    except _DuplicateKey as exc:
        raise ConfigError(str(path), str(exc.key),
                          f"each key once per section (given again on line {exc.line})"
                          ) from exc
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(str(path), "", f"valid YAML{line}") from exc


def shipped_names(folder: Path) -> list[str]:
    """Names (file stems) of the YAML files shipped in `folder`."""
    return sorted(p.stem for p in folder.glob("*.yaml"))


def shipped_or_file(name_or_path: str | Path, folder: Path, kind: str) -> Path:
    """A file by path, or a shipped one by name (`folder`/NAME.yaml, for a name with no
    suffix that is no file here); ConfigError naming the shipped ones for an unknown
    name (`kind`: what they are, e.g. "scenario")."""
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        path = folder / f"{name_or_path}.yaml"
        if not path.exists():
            raise ConfigError(str(name_or_path), "", f"a {kind} name (one of: "
                              + ", ".join(shipped_names(folder)) + ") or a YAML file")
    return path


def load_dataclass(cls: type[T], data: object, source: str, prefix: str = "",
                   base: object = None) -> T:
    """Build `cls` (a dataclass) from `data`; missing keys take their defaults.

    The defaults are those of `base` (an instance) when given, else the fields' own; a
    nested dataclass section starts from its field's default instance, so a partial
    section changes only the keys it names.
    """
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(source, prefix, "a mapping", type(data).__name__)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for key in data:
        if key not in fields:
            allowed = ", ".join(sorted(fields))
            raise ConfigError(source, _join(prefix, str(key)), f"one of the keys: {allowed}",
                              "unknown key")
    kwargs: dict[str, Any] = {}
    for name, fld in fields.items():
        key = _join(prefix, name)
        default = _default(fld, base)
        if name in data:
            tp = hints[name]
            if dataclasses.is_dataclass(tp) and dataclasses.is_dataclass(default):
                kwargs[name] = load_dataclass(typing.cast(type[Any], tp), data[name], source,
                                              key, default)
            else:
                kwargs[name] = _convert(tp, data[name], source, key, fld.metadata)
        elif default is not dataclasses.MISSING:
            kwargs[name] = default
        else:
            raise ConfigError(source, key, "a value (required key is missing)")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:  # cross-field checks in __post_init__
        raise ConfigError(source, prefix, f"consistent values ({exc})") from exc


def _default(fld: dataclasses.Field[Any], base: object) -> Any:
    if base is not None:
        return getattr(base, fld.name)
    if fld.default is not dataclasses.MISSING:
        return fld.default
    if fld.default_factory is not dataclasses.MISSING:
        return fld.default_factory()
    return dataclasses.MISSING


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _convert(tp: Any, value: object, source: str, key: str, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, source, key, meta)
    if dataclasses.is_dataclass(tp):
        return load_dataclass(typing.cast(type[Any], tp), value, source, key)
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(source, key, "one of " + ", ".join(map(repr, args)), value)
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(source, key, "a list", value)
        elem = args[0]
        items = tuple(_convert(elem, v, source, f"{key}[{i}]", meta) for i, v in enumerate(value))
        if len(args) == 2 and args[1] is Ellipsis:
            if not items and meta.get("nonempty", True):
                raise ConfigError(source, key, "a non-empty list", value)
            return items
        if len(items) != len(args):
            raise ConfigError(source, key, f"a list of {len(args)} items", value)
        return items
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, "true or false", value)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, "an integer", value)
        _check_range(value, source, key, meta)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(source, key, "a number", value)
        if not math.isfinite(value):
            raise ConfigError(source, key, "a finite number", value)
        _check_range(float(value), source, key, meta)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, "a string", value)
        choices = meta.get("choices")
        if choices is not None and value not in choices:
            raise ConfigError(source, key, "one of " + ", ".join(map(repr, choices)), value)
        return value
    raise ConfigError(source, key, f"a supported type (internal: {tp!r})")


def _check_range(value: float, source: str, key: str, meta: Mapping[str, Any]) -> None:
    lo, hi = meta.get("min"), meta.get("max")
    if lo is not None and value < lo:
        raise ConfigError(source, key, f"a value >= {lo}", value)
    if hi is not None and value > hi:
        raise ConfigError(source, key, f"a value <= {hi}", value)


def rng(lo: float | None = None, hi: float | None = None, **extra: Any) -> dict[str, Any]:
    """Field metadata for a range-checked number: `field(default=1.0, metadata=rng(0, 5))`."""
    return {"min": lo, "max": hi, **extra}
