"""One way to configure: typed dataclasses, layered settings, one ``--set`` grammar.

A configuration is a (frozen or plain) dataclass whose fields may be other dataclasses,
lists of dataclasses, tuples, ``Literal`` choices and optional values. Settings come in
layers, each with its source, applied by :func:`build` in one order for every command:
the dataclass defaults (``default``) < a YAML file or preset (its name) < command-line
options (``--particles``) < ``--set KEY=VALUE`` (``--set``). Click options carry no
defaults of their own: an option typed on the command line is a setting, one left out
keeps the value below it. What a command resolves after building (``auto`` -> the
device found, a method's likelihood scale) goes into the shown configuration with
:meth:`Configured.resolved`, so what ``--show-config`` prints is what runs. A key
is dotted (``filter.motion.sigma_m``, ``stages.0.epochs``); a value is YAML
(``yaml.safe_load``: ``0.2``, ``[100, 300]``, ``true``, ``null``, ``1e-3``) and is
checked against the field's type. An unknown key or a mistyped value raises
:class:`ConfigError` naming its source and listing the valid keys.

Numbers: every float setting must be finite (``.nan``, ``.inf`` are refused by key), and a
field may declare its physical range on its type with :class:`Range` (see its docstring),
checked for every setting the same way. YAML is read with a bound on what its aliases
expand to (:func:`load_yaml`), so a few hundred bytes cannot stand for 10^9 values.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import Field, dataclass, fields, is_dataclass
from typing import (
    Annotated,
    Any,
    Literal,
    TypeVar,
    Union,
    get_args,
    get_origin,
    get_type_hints,
)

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
class Range:
    """The physical range of a number setting, declared on the field's type::

        position_m: Annotated[float, Range(0, 1_000, unit="m")] = 4.0
        share: Share = 0.3                      # the aliases below: Share, Positive, ...
        altitude_range_m: Annotated[tuple[float, float], Range(0, 20_000, low_open=True)]

    The range applies to the number (or to each number of a tuple or list). :func:`build`
    refuses a value outside it (and any non-finite float, range or not) with a
    :class:`ConfigError` naming the key and the value's source; :func:`check_ranges`
    does the same for an instance built in code (call it from ``__post_init__``).
    """

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    """``low`` itself is outside the range (``> low``, not ``>= low``)."""
    high_open: bool = False
    unit: str = ""

    def describe(self) -> str:
        """``"in [0, 1]"``, ``"> 0 m"``, ``">= 10 m"`` ..."""
        unit = f" {self.unit}" if self.unit else ""
        if math.isinf(self.high):
            return f"{'>' if self.low_open else '>='} {self.low:g}{unit}"
        if math.isinf(self.low):
            return f"{'<' if self.high_open else '<='} {self.high:g}{unit}"
        left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
        return f"in {left}{self.low:g}, {self.high:g}{right}{unit}"

    def contains(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below


Positive = Annotated[float, Range(0.0, low_open=True)]
"""A float setting that must be > 0 (a scale, a noise that may not vanish)."""
NonNegative = Annotated[float, Range(0.0)]
"""A float setting that must be >= 0 (a noise, a distance, a duration)."""
Share = Annotated[float, Range(0.0, 1.0)]
"""A float setting in [0, 1] (a probability, a share of the particles)."""


def _number_problem(value: Any, bounds: Range | None) -> str | None:
    """Why ``value`` (a number, or a tuple/list of numbers) is not a valid setting."""
    values = value if isinstance(value, tuple | list) else (value,)
    for number in values:
        if isinstance(number, bool) or not isinstance(number, int | float):
            continue
        if isinstance(number, float) and not math.isfinite(number):
            return f"must be a finite number, got {value!r}"
        if bounds is not None and not bounds.contains(number):
            return f"must be {bounds.describe()}, got {value!r}"
    return None


def _ranges(tp: Any) -> tuple[Any, Range | None]:
    """``tp`` without its ``Annotated`` layer, and the :class:`Range` it declares."""
    if get_origin(tp) is Annotated:
        base, *extras = get_args(tp)
        found = [e for e in extras if isinstance(e, Range)]
        return base, (found[0] if found else None)
    return tp, None


def number_problems(instance: Any) -> Iterator[tuple[str, str]]:
    """(dotted key, problem) of every number setting of the dataclass ``instance`` that is
    not finite or lies outside the :class:`Range` its field declares."""
    yield from _tree_problems(type(instance), _as_tree(instance), "")


def _tree_problems(cls: type, tree: Any, prefix: str) -> Iterator[tuple[str, str]]:
    """:func:`number_problems` of ``tree``, the nested dicts of a ``cls`` instance."""
    if not isinstance(tree, dict):
        return
    hints = get_type_hints(cls, include_extras=True)
    for f in fields(cls):
        tp, bounds = _ranges(hints[f.name])
        value = _as_tree(tree.get(f.name))
        key = f"{prefix}{f.name}"
        nested = tp if is_dataclass(tp) else _optional_dataclass(tp)
        item = _list_item(tp)
        if nested is not None and isinstance(value, dict):
            yield from _tree_problems(typing.cast(type, nested), value, key + ".")
        elif item is not None and is_dataclass(item) and isinstance(value, list):
            for index, entry in enumerate(value):
                yield from _tree_problems(typing.cast(type, item), entry, f"{key}.{index}.")
        else:
            problem = _number_problem(value, bounds)
            if problem is not None:
                yield key, problem


def check_ranges(instance: Any) -> None:
    """Raise :class:`ConfigError` naming the first setting of ``instance`` (a dataclass)
    that is not finite or is outside its :class:`Range`."""
    for key, problem in number_problems(instance):
        raise ConfigError(f"{type(instance).__name__}.{key} {problem}")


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

    def resolved(self, key: str, value: Any, how: str) -> Configured[T]:
        """This configuration with leaf ``key`` set to ``value``, its source noting ``how``
        the command resolved it (``default, resolved: auto -> cpu``)."""
        built = _replaced(self.value, key.split("."), value)
        return Configured(built, {**self.sources, key: f"{self.sources[key]}, resolved: {how}"})

    def show(self) -> str:
        """Every key with its value and source, one per line (``key: value  # source``);
        the lines are valid YAML."""
        width = max((len(k) for k in self.sources), default=0)
        lines = []
        for key, source in self.sources.items():
            text = format_value(lookup(self.value, key))
            lines.append(f"{key + ':':<{width + 1}} {text:<12}  # {source}")
        return "\n".join(lines) + "\n"


def _replaced(value: Any, parts: Sequence[str], new: Any) -> Any:
    """``value`` (a dataclass instance or a list) with the leaf at ``parts`` set to ``new``;
    every value off the path is kept as it is (an optional nested dataclass stays one)."""
    if not parts:
        return new
    head, rest = parts[0], parts[1:]
    if isinstance(value, list):
        index = int(head)
        return [_replaced(v, rest, new) if i == index else v for i, v in enumerate(value)]
    return dataclasses.replace(value, **{head: _replaced(getattr(value, head), rest, new)})


MAX_YAML_NODES = 100_000
"""Most nodes a YAML document of settings may stand for once its aliases are followed (a
config has a few hundred; the 600-byte "billion laughs" of nine nested anchors, 10^9)."""


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.MappingNode):
        return [part for pair in node.value for part in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _expanded_size(root: yaml.Node, source: str) -> int:
    """Nodes of ``root`` with every alias expanded (shared nodes counted each time they
    are used, in one pass over the distinct nodes); a ConfigError past
    :data:`MAX_YAML_NODES` or for an alias inside its own anchor."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, finished = stack.pop()
        if finished:
            open_nodes.discard(id(node))
            sizes[id(node)] = 1 + sum(sizes[id(child)] for child in _children(node))
            if sizes[id(node)] > MAX_YAML_NODES:
                raise ConfigError(
                    f"{source}: the YAML expands to over {MAX_YAML_NODES:,} values through "
                    "its aliases (&anchor/*alias); write the settings out"
                )
            continue
        if id(node) in sizes:
            continue
        if id(node) in open_nodes:
            raise ConfigError(f"{source}: a YAML alias refers to its own anchor (recursive)")
        open_nodes.add(id(node))
        stack.append((node, True))
        stack.extend((child, False) for child in _children(node) if id(child) not in sizes)
    return sizes[id(root)]


def load_yaml(text: str, source: str) -> Any:
    """The YAML document ``text`` (safe types only), refused with a :class:`ConfigError`
    naming ``source`` when it is invalid or its aliases expand past
    :data:`MAX_YAML_NODES`. Every YAML read of a user's file or value goes through here."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _expanded_size(node, source)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: not valid YAML ({' '.join(str(exc).split())})") from None
    except RecursionError:
        raise ConfigError(f"{source}: the YAML is nested too deeply") from None
    finally:
        loader.dispose()


def parse_set(items: Sequence[str], source: str = SET) -> list[Setting]:
    """``KEY=VALUE`` strings -> settings (values parsed as YAML)."""
    settings = []
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{source} {item!r}: expected KEY=VALUE, e.g. {source} seed=3")
        try:
            value = load_yaml(raw, f"{source} {item!r}") if raw.strip() else None
        except ConfigError as exc:
            if "not valid YAML" in str(exc):
                raise ConfigError(f"{source} {item!r}: the value is not valid YAML") from None
            raise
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


MAX_YAML_BYTES = 1 << 20
"""Largest settings file read (a config has a few kilobytes; pure-Python YAML parsing of
50 MB takes minutes)."""


def read_yaml_text(path: Any) -> str:
    """The UTF-8 text of the settings file ``path`` (a Path or a package resource), at
    most :data:`MAX_YAML_BYTES`; a :class:`ConfigError` naming the file otherwise."""
    try:
        with path.open("rb") as handle:
            data = handle.read(MAX_YAML_BYTES + 1)
        if len(data) > MAX_YAML_BYTES:
            raise ConfigError(
                f"{path}: larger than {MAX_YAML_BYTES >> 20} MiB; not a settings file"
            )
        return data.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read config ({exc})") from None


def read_yaml(path: Any, source: str | None = None) -> list[Setting]:
    """The settings of a YAML file (a mapping at the top), its source its file name."""
    name: str = source or str(getattr(path, "name", path))
    data = load_yaml(read_yaml_text(path), str(path))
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
        return _coerce_tuple(value, get_args(tp))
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
    return _coerce_scalar(value, tp)


def _coerce_tuple(value: Any, args: tuple[Any, ...]) -> tuple[Any, ...]:
    """``value`` as ``tuple[args]`` (``tuple[X, ...]``: any length)."""
    if not isinstance(value, list | tuple):
        raise ValueError(f"expected a list, got {value!r}")
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(coerce(v, args[0]) for v in value)
    if len(value) != len(args):
        raise ValueError(f"expected a list of {len(args)} values, got {value!r}")
    return tuple(coerce(v, a) for v, a in zip(value, args, strict=True))


def _coerce_scalar(value: Any, tp: Any) -> Any:
    """``value`` as ``bool``, ``int``, ``float`` (finite), ``str`` or another plain type."""
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ValueError(f"expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ValueError(f"expected an integer, got {value!r}")
    if tp is float:
        number = _as_float(value)
        if number is None:
            raise ValueError(f"expected a number, got {value!r}")
        if not math.isfinite(number):
            raise ValueError(f"expected a finite number, got {value!r}")
        return number
    if tp is str:
        if isinstance(value, str):
            return value
        raise ValueError(f"expected text, got {value!r}")
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ValueError(f"expected {_type_name(tp)}, got {value!r}")
    return value


def _as_float(value: Any) -> float | None:
    """A YAML number (or number text: YAML 1.1 reads ``1e-3`` as text) as a float."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return None
    return None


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


def build(
    cls: type[T],
    file: Sequence[Setting] = (),
    options: Sequence[Setting] = (),
    overrides: Sequence[str] = (),
    base: T | None = None,
) -> Configured[T]:
    """The configuration of a command, its layers in the one order every command uses:
    ``base`` (default: ``cls()``, the dataclass defaults) < ``file`` (a YAML file's, a
    preset's or a suite's settings) < ``options`` (the command-line options given, see
    ``mafs_tools.cli.settings.given_options``) < ``overrides`` (``--set KEY=VALUE``
    strings). Within a layer later settings win.

    Raises :class:`ConfigError` naming the source of a bad key or value (and listing the
    valid keys), or the sources involved when the result fails its own validation.
    """
    settings = [*file, *options, *parse_set(overrides)]
    tree = _as_tree(base if base is not None else cls())
    keys = valid_keys(cls, tree)
    sources = dict.fromkeys(keys, DEFAULT)
    for setting in settings:
        changed = _assign(cls, tree, setting, keys)
        keys = valid_keys(cls, tree)  # a list may have changed length
        sources = {k: sources.get(k, setting.source) for k in keys}
        sources.update((k, setting.source) for k in changed if k in sources)
    for key, problem in _tree_problems(cls, tree, ""):
        raise ConfigError(f"{_source_of(key, sources, settings)}: {key} {problem}")
    return Configured(_try_build(cls, tree, settings), sources)


def _source_of(key: str, sources: dict[str, str], settings: Sequence[Setting]) -> str:
    """The source of leaf ``key``, or of the nearest leaf above it (``localize.prior`` for
    ``localize.prior.lat``)."""
    parts = key.split(".")
    for end in range(len(parts), 0, -1):
        prefix = ".".join(parts[:end])
        if prefix in sources:
            return sources[prefix]
    return _describe_sources(settings)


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
