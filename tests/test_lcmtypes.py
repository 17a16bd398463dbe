"""Every LCM type encodes and decodes to the same values (filled with seeded non-trivial data)."""

import importlib
import pkgutil

import atlas_lcm
import numpy as np
import pytest


def _all_types():
    out = []
    for m in pkgutil.iter_modules(atlas_lcm.__path__):
        mod = importlib.import_module(f"atlas_lcm.{m.name}")
        out.append(getattr(mod, m.name))
    return out


def _fill(obj, rng, depth=0):
    """Fill every field of an lcm-gen object, sizing variable arrays from their count fields."""
    names = obj.__slots__
    dims = obj.__dimensions__ if hasattr(obj, "__dimensions__") else [None] * len(names)
    types = obj.__typenames__
    for name, typ in zip(names, types, strict=True):
        is_count = name.startswith("num_") or name in ("nq", "nv")
        if is_count and typ in ("int8_t", "int16_t", "int32_t", "int64_t"):
            setattr(obj, name, int(rng.integers(1, 4)))
    for name, typ, dim in zip(names, types, dims, strict=True):
        if name.startswith("num_") or name in ("nq", "nv"):
            continue
        shape = [getattr(obj, d) if isinstance(d, str) else d for d in (dim or [])]
        setattr(obj, name, _value(typ, shape, rng, depth))


def _scalar(typ, rng, depth):
    if typ == "double" or typ == "float":
        return float(rng.normal()) if typ == "double" else float(np.float32(rng.normal()))
    if typ == "boolean":
        return bool(rng.integers(0, 2))
    if typ == "string":
        return f"s{int(rng.integers(0, 1000))}"
    if typ in ("int8_t", "int16_t", "int32_t", "int64_t"):
        return int(rng.integers(-100, 100))
    cls = getattr(importlib.import_module(f"atlas_lcm.{typ.split('.')[-1]}"), typ.split(".")[-1])
    o = cls()
    _fill(o, rng, depth + 1)
    return o


def _value(typ, shape, rng, depth):
    if not shape:
        return _scalar(typ, rng, depth)
    return [_value(typ, shape[1:], rng, depth) for _ in range(shape[0])]


def _as_plain(x):
    if hasattr(x, "__slots__"):
        return {n: _as_plain(getattr(x, n)) for n in x.__slots__}
    if isinstance(x, (list, tuple)):
        return [_as_plain(v) for v in x]
    return x


@pytest.mark.parametrize("cls", _all_types(), ids=lambda c: c.__name__)
def test_round_trip(cls):
    rng = np.random.default_rng(7)
    msg = cls()
    _fill(msg, rng)
    data = msg.encode()
    back = cls.decode(data)
    assert _as_plain(back) == _as_plain(msg)
    assert back.encode() == data


def test_every_type_starts_with_utime():
    for cls in _all_types():
        if cls.__name__ in ("footstep_t", "walking_phase_t"):
            continue  # nested types carry their parent's utime
        assert cls.__slots__[0] == "utime", cls.__name__


def test_decode_rejects_foreign_bytes():
    with pytest.raises(ValueError):
        atlas_lcm.sensors_t.decode(b"\x00" * 16)
