"""Overrides of the frozen config dataclasses: the one `--set SECTION.FIELD=VALUE` path.

Every service (controller, planner, estimator) and the scenario commands take repeatable
`--set PATH=VALUE` options: PATH names a field of the service's config, dotted through nested
sections (`contact.toe_off_free_pitch`, `base.sigma_p`, `swing_clearance_m`), VALUE is JSON
(`5`, `0.8`, `true`, `null`, `[1, 0.5]`) or else a plain string. `parse_sets` turns the options
into a nested dict, `merge` applies such a dict to a config with type checks, and `set_args` turns
a dict back into the options (the scenario registry's one way of passing configs to a service).
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

C = TypeVar("C")


class ConfigError(ValueError):
    """An override or config file that does not fit its config dataclass."""


def parse_sets(items: Iterable[str], option: str = "--set") -> dict:
    """["contact.mu=0.5", "dt=0.001"] -> {"contact": {"mu": 0.5}, "dt": 0.001}; a later item for the
    same field wins. Only the syntax is checked here; names and types by `merge`."""
    out: dict = {}
    for item in items:
        key, sep, raw = item.partition("=")
        path = key.strip().split(".")
        if not sep or not all(path):
            raise ConfigError(f"{option} {item!r}: expected SECTION.FIELD=VALUE or FIELD=VALUE")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = out
        for part in path[:-1]:
            sub = node.setdefault(part, {})
            if not isinstance(sub, dict):
                raise ConfigError(f"{option} {item!r}: {part} was set to a value, not a section")
            node = sub
        node[path[-1]] = value
    return out


def add_service_set_arguments(ap) -> None:
    """--controller-set, --planner-set, --estimator-set (repeatable, VALUE as JSON) on an argparse
    parser of a command that starts the services (the scenario command, the in-process harness)."""
    for service, cls, meta, example in (
        ("controller", "ControllerConfig", "SECTION.FIELD=VALUE", "solver.equality_fast_path=true"),
        ("planner", "PlannerConfig", "[SECTION.]FIELD=VALUE", "swing_clearance_m=0.12"),
        ("estimator", "EstimatorConfig", "[SECTION.]FIELD=VALUE", "anchor_at_cop=true"),
    ):
        ap.add_argument(f"--{service}-set", action="append", default=[], metavar=meta,
                        help=f"{cls} override on top of the scenario's (VALUE as JSON), e.g. {example}")


def set_args(overrides: Mapping, option: str = "--set", prefix: str = "") -> list[str]:
    """{"a": 1, "s": {"b": True}} -> ["--set", "a=1", "--set", "s.b=true"] (values as JSON): the
    inverse of `parse_sets`."""
    out: list[str] = []
    for key, value in overrides.items():
        if isinstance(value, Mapping):
            out += set_args(value, option, f"{prefix}{key}.")
        else:
            out += [option, f"{prefix}{key}={json.dumps(value)}"]
    return out


def deep_update(base: Mapping, overrides: Mapping) -> dict:
    """`base` with `overrides` on top, nested sections merged field by field (neither is changed)."""
    out = dict(base)
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_update(out[key], value)
        else:
            out[key] = value
    return out


def merge(config: C, overrides: Mapping, where: str = "") -> C:
    """`config` with the fields in `overrides` replaced ({field: value}; a nested config section as a
    dict of its fields, or as an instance of its dataclass). Each value is checked against the
    field's annotation (an int is taken for a float, a list for a tuple); an unknown field or a
    wrong type raises ConfigError naming the field and, for an unknown one, the known ones. The
    dataclass's own checks (__post_init__) run as usual."""
    if not isinstance(overrides, Mapping):
        raise ConfigError(f"{where or type(config).__name__}: expected an object of fields, "
                          f"got {overrides!r}")
    fields = {f.name: f for f in dataclasses.fields(config)}
    hints = typing.get_type_hints(type(config))
    changes = {}
    for key, value in overrides.items():
        name = f"{where}.{key}" if where else key
        if key not in fields:
            raise ConfigError(f"{name}: unknown field of {type(config).__name__} "
                              f"(known: {', '.join(fields)})")
        current = getattr(config, key)
        if dataclasses.is_dataclass(current):
            if isinstance(value, type(current)):  # a whole section given as its dataclass
                changes[key] = value
                continue
            if not isinstance(value, Mapping):
                raise ConfigError(f"{name} is a section: set its fields "
                                  f"({', '.join(f.name for f in dataclasses.fields(current))})")
            changes[key] = merge(current, value, name)
        else:
            changes[key] = _coerce(hints[key], value, name)
    return dataclasses.replace(config, **changes)



def _coerce(t: Any, value: Any, where: str) -> Any:
    """`value` as type `t` (float, int, bool, str, X | None, tuple[X, ...], tuple[X, Y]) or ConfigError."""
    origin, args = typing.get_origin(t), typing.get_args(t)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return _coerce(inner[0], value, where)
        raise ConfigError(f"{where}: cannot set a field of type {t}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {value!r}")
        return tuple(_coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if t is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if t is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if t is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if t is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: cannot set a field of type {t}")
