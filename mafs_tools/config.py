"""One way to configure: typed dataclasses, layered settings, one ``--set`` grammar.

A configuration is a (frozen or plain) dataclass whose fields may be other dataclasses,
lists of dataclasses, tuples, ``Literal`` choices and optional values. Settings come in
layers, each with its source: the dataclass defaults (``default``), YAML files (their
name), command-line options (``--particles``) and ``--set KEY=VALUE`` (``--set``). A key
is dotted (``filter.motion.sigma_m``, ``stages.0.epochs``); a value is YAML
(``yaml.safe_load``: ``0.2``, ``[100, 300]``, ``true``, ``null``, ``1e-3``) and is
checked against the field's type. An unknown key or a mistyped value raises
:class:`ConfigError` naming its source and listing the valid keys.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import Field, dataclass, fields, is_dataclass
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from mafs_tools.errors import ConfigError, MafsError

T = TypeVar("T")


def dataclass_fields(cls: object) -> tuple[Field[Any], ...]:
    """``dataclasses.fields`` of a dataclass (class or instance), refusing anything else."""
    if not is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    return fields(cls)


DEFAULT = "default"
SET = "--set"


@dataclass(frozen=True)
class Setting:
    """One value for one dotted key, and where it came from."""

    key: str
    value: Any
    source: str


@dataclass(frozen=True)
class Configured(typing.Generic[T]):
    """A built configuration and the source of every leaf key's value."""

    value: T
    sources: dict[str, str]

    def show(self) -> str:
        """Every key with its value and source, one per line (``key: value  # source``);
        the lines are valid YAML."""
        width = max((len(k) for k in self.sources), default=0)
        lines = []
        for key, source in self.sources.items():
            text = format_value(lookup(self.value, key))
            lines.append(f"{key + ':':<{width + 1}} {text:<12}  # {source}")
        return "\n".join(lines) + "\n"


def parse_set(items: Sequence[str], source: str = SET) -> list[Setting]:
    """``KEY=VALUE`` strings -> settings (values parsed as YAML)."""
    settings = []
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{source} {item!r}: expected KEY=VALUE, e.g. {source} seed=3")
        try:
            value = yaml.safe_load(raw) if raw.strip() else None
        except yaml.YAMLError:
            raise ConfigError(f"{source} {item!r}: the value is not valid YAML") from None
        settings.append(Setting(key, value, source))
    return settings


def flatten(data: Mapping[str, Any], source: str, prefix: str = "") -> list[Setting]:
    """A nested mapping (a YAML document) -> one setting per leaf (lists are leaves)."""
    settings: list[Setting] = []
    for name, value in data.items():
        key = f"{prefix}{name}"
        if isinstance(value, Mapping) and value:
            settings.extend(flatten(value, source, key + "."))
        else:
            settings.append(Setting(key, value, source))
    return settings


def read_yaml(path: Any, source: str | None = None) -> list[Setting]:
    """The settings of a YAML file (a mapping at the top), its source its file name."""
    name: str = source or str(getattr(path, "name", path))
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read config ({exc})") from None
    if data is None:
        return []
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a mapping of settings, got {type(data).__name__}")
    return flatten(data, name)


# ----------------------------------------------------------------------------- types


def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def _optional_dataclass(tp: Any) -> type | None:
    """The dataclass of ``X | None`` (a leaf that takes a mapping), else None."""
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and is_dataclass(args[0]):
            return typing.cast(type, args[0])
    return None


def _list_item(tp: Any) -> Any:
    if get_origin(tp) is list:
        (item,) = get_args(tp) or (Any,)
        return item
    return None


def valid_keys(cls: type, value: Any = None, prefix: str = "") -> list[str]:
    """Every leaf key of ``cls`` in field order; list entries of dataclasses are indexed
    for the lists ``value`` (an instance or its tree) holds."""
    keys: list[str] = []
    hints = _hints(cls)
    tree = _as_tree(value) if value is not None else None
    for f in fields(cls):
        tp = hints[f.name]
        key = f"{prefix}{f.name}"
        current = tree.get(f.name) if isinstance(tree, dict) else None
        item = _list_item(tp)
        if is_dataclass(tp):
            keys.extend(valid_keys(typing.cast(type, tp), current, key + "."))
        elif item is not None and is_dataclass(item) and isinstance(current, list):
            for index, entry in enumerate(current):
                keys.extend(valid_keys(typing.cast(type, item), entry, f"{key}.{index}."))
        else:
            keys.append(key)
    return keys


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(str(a) for a in get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin in (tuple, list):
        return "a list"
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


def coerce(value: Any, tp: Any) -> Any:
    """``value`` (from YAML) as type ``tp``; raises ValueError saying what was expected."""
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return coerce(value, arg)
            except (ValueError, TypeError, MafsError):
                continue
        raise ValueError(f"expected {_type_name(tp)}, got {value!r}")
    if origin is Literal:
        if value in get_args(tp):
            return value
        raise ValueError(f"expected {_type_name(tp)}, got {value!r}")
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ValueError(f"expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0]) for v in value)
        if len(value) != len(args):
            raise ValueError(f"expected a list of {len(args)} values, got {value!r}")
        return tuple(coerce(v, a) for v, a in zip(value, args, strict=True))
    if origin is list:
        if not isinstance(value, list | tuple):
            raise ValueError(f"expected a list, got {value!r}")
        item = _list_item(tp)
        return [coerce(v, item) for v in value]
    if isinstance(tp, type) and is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ValueError(f"expected a mapping of {tp.__name__} settings, got {value!r}")
        return construct(tp, value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ValueError(f"expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ValueError(f"expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):  # YAML 1.1 reads 1e-3 as text
            try:
                return float(value)
            except ValueError:
                pass
        raise ValueError(f"expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ValueError(f"expected text, got {value!r}")
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ValueError(f"expected {_type_name(tp)}, got {value!r}")
    return value


def construct(cls: type[T], data: Mapping[str, Any]) -> T:
    """``cls(**data)`` with every value coerced to its field's type (nested mappings too)."""
    hints = _hints(cls)
    names = {f.name for f in fields(typing.cast(Any, cls))}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown settings {', '.join(unknown)} of {cls.__name__}")
    return cls(**{name: coerce(value, hints[name]) for name, value in data.items()})


# ----------------------------------------------------------------------------- layers


def _as_tree(value: Any) -> Any:
    """A dataclass instance as nested dicts (lists of dataclasses as lists of dicts)."""
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: _as_tree(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, list):
        return [_as_tree(v) for v in value]
    return value


def _from_tree(cls: type[T], tree: dict[str, Any]) -> T:
    hints = _hints(cls)
    values: dict[str, Any] = {}
    for f in dataclass_fields(cls):
        tp = hints[f.name]
        raw = tree[f.name]
        item = _list_item(tp)
        if is_dataclass(tp) and isinstance(raw, dict):
            values[f.name] = _from_tree(typing.cast(type, tp), raw)
        elif item is not None and is_dataclass(item) and isinstance(raw, list):
            values[f.name] = [
                _from_tree(typing.cast(type, item), v) if isinstance(v, dict) else v for v in raw
            ]
        else:
            values[f.name] = raw
    return cls(**values)


def _describe_sources(settings: Sequence[Setting]) -> str:
    return ", ".join(dict.fromkeys(s.source for s in settings)) or DEFAULT


def _unknown(setting: Setting, keys: list[str]) -> ConfigError:
    return ConfigError(
        f"{setting.source}: unknown setting {setting.key!r}; valid keys: {', '.join(keys)}"
    )


def _assign(cls: type, tree: dict[str, Any], setting: Setting, keys: list[str]) -> list[str]:
    """Put ``setting`` into ``tree``; returns the leaf keys it set."""
    parts = setting.key.split(".")
    node: Any = tree
    tp: Any = cls
    path: list[str] = []
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(
                    f"{setting.source}: {setting.key}: {'.'.join(path)} has {len(node)} "
                    f"entries (0..{len(node) - 1})"
                )
            index = int(part)
            tp = _list_item(tp)
            if last:
                node[index] = _coerced(setting, tp)
                return [k for k in keys if k.startswith(f"{'.'.join([*path, part])}.")]
            node, path = node[index], [*path, part]
            continue
        if not is_dataclass(tp) or part not in node:
            raise _unknown(setting, keys)
        field_tp = _hints(typing.cast(type, tp))[part]
        path.append(part)
        if last:
            if is_dataclass(field_tp) and not isinstance(setting.value, Mapping):
                raise _unknown(setting, keys)
            coerced = _coerced(setting, field_tp)
            item = _list_item(field_tp)
            nested = is_dataclass(field_tp) or (item is not None and is_dataclass(item))
            node[part] = _as_tree(coerced) if nested else coerced
            prefix = ".".join(path)
            return [k for k in keys if k == prefix or k.startswith(prefix + ".")] or [prefix]
        node, tp = node[part], field_tp
        if node is None or not isinstance(node, dict | list):
            raise _unknown(setting, keys)
    raise _unknown(setting, keys)  # pragma: no cover - the loop always returns


def _coerced(setting: Setting, tp: Any) -> Any:
    try:
        return coerce(setting.value, tp)
    except (ValueError, TypeError, MafsError) as exc:
        raise ConfigError(f"{setting.source}: {setting.key}: {exc}") from None


def build(cls: type[T], settings: Sequence[Setting], base: T | None = None) -> Configured[T]:
    """``base`` (default: ``cls()``) with ``settings`` applied in order, later ones winning.

    Raises :class:`ConfigError` naming the source of a bad key or value (and listing the
    valid keys), or the sources involved when the result fails its own validation.
    """
    tree = _as_tree(base if base is not None else cls())
    keys = valid_keys(cls, tree)
    sources = dict.fromkeys(keys, DEFAULT)
    for setting in settings:
        changed = _assign(cls, tree, setting, keys)
        keys = valid_keys(cls, tree)  # a list may have changed length
        sources = {k: sources.get(k, setting.source) for k in keys}
        sources.update((k, setting.source) for k in changed if k in sources)
    return Configured(_try_build(cls, tree, settings), sources)


def _try_build(cls: type[T], tree: dict[str, Any], settings: Sequence[Setting]) -> T:
    try:
        return _from_tree(cls, tree)
    except (MafsError, ValueError, TypeError) as exc:
        raise ConfigError(f"{_describe_sources(settings)}: {exc}") from None


def lookup(value: Any, key: str) -> Any:
    """The value at dotted ``key`` of a dataclass instance."""
    for part in key.split("."):
        value = value[int(part)] if isinstance(value, list) else getattr(value, part)
    return value


def format_value(value: Any) -> str:
    """A value as one line of YAML flow style."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = _as_tree(value)
    if isinstance(value, tuple):
        value = list(value)
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    return text.removesuffix("\n...").removesuffix("...").strip()
