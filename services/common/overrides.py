"""Field overrides of frozen config dataclasses, shared by the services' configs."""

from __future__ import annotations

import dataclasses
from typing import TypeVar

C = TypeVar("C")


def with_overrides(config: C, overrides: dict) -> C:
    """`config` with {field: value} replaced; a dict value replaces fields of that nested config
    section ({"base": {"sigma_p": 0.001}}). Unknown fields raise TypeError naming them."""
    kw = {}
    for key, value in overrides.items():
        if isinstance(value, dict):
            kw[key] = dataclasses.replace(getattr(config, key), **value)
        else:
            kw[key] = value
    return dataclasses.replace(config, **kw)
