"""Declared configuration options: a dataclass field with its description, range and
choices, so that one place owns every default (deco_core.config assembles them into
the localizer schema; the node's parameters and config/deco.yaml are generated from it).

Ranges are closed intervals and always finite: a value of 1e300 or NaN is as wrong as
a negative one, and an upper bound keeps a typo from hanging the node.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import field
from typing import Any

META_KEY = "deco"


@dataclasses.dataclass(frozen=True)
class OptionMeta:
    help: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    odd: bool = False


def option(default: Any, help: str, *, range: tuple[float, float] | None = None,
           choices: tuple[str, ...] | None = None, odd: bool = False):
    """A dataclass field carrying its description, range and choices."""
    meta = {META_KEY: OptionMeta(help, range, tuple(choices) if choices is not None else None, odd)}
    if isinstance(default, (list, tuple)):
        value = tuple(default)
        return field(default_factory=lambda: value, metadata=meta)
    return field(default=default, metadata=meta)


def meta_of(f: dataclasses.Field) -> OptionMeta | None:
    return f.metadata.get(META_KEY)


def check_options(obj: Any) -> None:
    """Raise ValueError naming the first field of ``obj`` outside its range or choices."""
    for f in dataclasses.fields(obj):
        meta = meta_of(f)
        if meta is None:
            continue
        value = getattr(obj, f.name)
        items = value if isinstance(value, tuple) else (value,)
        for item in items:
            _check_one(f.name, item, meta)


def _check_one(name: str, value: Any, meta: OptionMeta) -> None:
    if meta.choices is not None and value not in meta.choices:
        raise ValueError(f"{name} must be one of {list(meta.choices)}, got {value!r}")
    if meta.range is not None and not isinstance(value, bool) and isinstance(value, (int, float)):
        lo, hi = meta.range
        if not (math.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{name} must be in [{_num(lo)}, {_num(hi)}], got {value!r}")
    if meta.odd and value % 2 == 0:
        raise ValueError(f"{name} must be odd, got {value!r}")


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(x)
