"""The estimator registry and estimator specs ``NAME[:key=value,...,name=CHANNEL]``."""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass, field
from typing import Any

from toolkit.errors import ParameterError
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
        raise ParameterError("estimator", f"unknown estimator; available: {', '.join(names())}", name)
    return _REGISTRY[name]


@dataclass(frozen=True)
class EstimatorSpec:
    """One estimate channel to make: estimator ``estimator`` with ``params``, written as source ``name``
    (``/<subject>/<sensor>/orientation/<name>``).  ``name`` defaults to the estimator's name; distinct names
    let one archive hold several variants of one estimator (a parameter sweep)."""

    estimator: str
    params: dict[str, Any] = field(default_factory=dict)
    name: str = ""

    def __post_init__(self) -> None:
        if not self.name:
            object.__setattr__(self, "name", self.estimator)

    @property
    def cls(self) -> type[Estimator]:
        return get(self.estimator)

    def __str__(self) -> str:
        items = [f"{k}={v}" for k, v in self.params.items()]
        if self.name != self.estimator:
            items.append(f"name={self.name}")
        return self.estimator + (":" + ",".join(items) if items else "")


NAME_KEY = "name"
"""The spec key that names the channel instead of setting a parameter."""
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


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


def parse_spec(spec: str, parameter: str = "estimators") -> EstimatorSpec:
    """``"seed:window_s=0.2,name=seed_w02"`` -> ``EstimatorSpec("seed", {"window_s": 0.2}, "seed_w02")``.

    Values are read as bool (``true``/``false``), int, float or else text.  ``name`` is the channel's source
    name (letters, digits, ``_ . -``; default the estimator's).  Errors are :class:`ParameterError` of
    ``parameter``.
    """
    est, _, rest = spec.partition(":")
    params: dict[str, Any] = {}
    name = ""
    if rest:
        for item in rest.split(","):
            key, eq, val = item.partition("=")
            key = key.strip()
            if not eq or not key:
                raise ParameterError(parameter, "expected NAME[:key=value,...]", spec)
            if key in params or (key == NAME_KEY and name):
                raise ParameterError(parameter, f"{key} is given twice", spec)
            if key == NAME_KEY:
                name = val.strip()
                if not _NAME_RE.match(name):
                    raise ParameterError(parameter, f"name {name!r}: expected letters, digits, '_', '.' or '-' "
                                         "(it becomes a topic segment)", spec)
            else:
                params[key] = _value(val.strip())
    if est.strip() not in names():
        raise ParameterError(parameter, f"unknown estimator {est.strip()!r}; available: {', '.join(names())}", spec)
    cls = get(est.strip())
    unknown = set(params) - set(cls.defaults)
    if unknown:
        raise ParameterError(parameter, f"unknown parameter(s) {', '.join(sorted(unknown))}; "
                             f"{cls.name} takes {', '.join(sorted(cls.defaults)) or 'none'} (and name=)", spec)
    return EstimatorSpec(cls.name, params, name)


def as_spec(spec: str | EstimatorSpec | tuple[str, dict[str, Any]], parameter: str = "estimators") -> EstimatorSpec:
    """A spec string, an :class:`EstimatorSpec` or an ``(estimator, params)`` pair (``params`` may hold
    ``name``, as the text does) -> an EstimatorSpec."""
    if isinstance(spec, EstimatorSpec):
        return spec
    if isinstance(spec, str):
        return parse_spec(spec, parameter)
    est, params = spec
    params = dict(params)
    name = params.pop(NAME_KEY, "")
    return EstimatorSpec(get(est).name, params, str(name))
