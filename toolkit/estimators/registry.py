"""The estimator registry and the ``--estimator NAME[:key=value,...]`` syntax."""

from __future__ import annotations

import importlib
from typing import Any

from toolkit.errors import UserError
from toolkit.estimators.base import Estimator

_REGISTRY: dict[str, type[Estimator]] = {}

# Modules that define estimators, imported on first use (one line per estimator module).
_MODULES = ("seed", "triad", "gyrofree", "gyrofree_zerophase", "vqf_ref")


def register(cls: type[Estimator]) -> type[Estimator]:
    """Class decorator: make an estimator available by its ``name``."""
    _REGISTRY[cls.name] = cls
    return cls


_loaded = False


def _load() -> None:
    # Always import every module once: an estimator module imported directly registers itself early, and
    # an empty-registry test would then never load the others.
    global _loaded
    if _loaded:
        return
    _loaded = True
    for mod in _MODULES:
        importlib.import_module(f"toolkit.estimators.{mod}")


def names() -> list[str]:
    _load()
    return sorted(_REGISTRY)


def get(name: str) -> type[Estimator]:
    _load()
    if name not in _REGISTRY:
        raise UserError(f"unknown estimator {name!r}; available: {', '.join(names())}")
    return _REGISTRY[name]


def _value(text: str) -> Any:
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def parse_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"seed:window_s=0.2,foo=1"`` -> ``("seed", {"window_s": 0.2, "foo": 1})``."""
    name, _, rest = spec.partition(":")
    params: dict[str, Any] = {}
    if rest:
        for item in rest.split(","):
            key, eq, val = item.partition("=")
            if not eq or not key.strip():
                raise UserError(f"--estimator {spec!r}: expected NAME:key=value[,key=value...]")
            params[key.strip()] = _value(val.strip())
    cls = get(name.strip())
    unknown = set(params) - set(cls.defaults)
    if unknown:
        raise UserError(f"--estimator {spec!r}: unknown parameter(s) {', '.join(sorted(unknown))}; "
                        f"{cls.name} takes {', '.join(sorted(cls.defaults)) or 'none'}")
    return cls.name, params
