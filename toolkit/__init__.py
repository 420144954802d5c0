"""gyrofree: long-term human motion capture with accelerometers and magnetometers.

Notebook API (:mod:`toolkit.api`)::

    import toolkit
    rec = toolkit.read("trial.mcap", start="2024-01-01T09:00:00Z")  # arrays per sensor
    q = toolkit.estimate("seed", acc, mag, fs)                       # (N, 4) quaternions, sensor -> ENU
    toolkit.evaluate("trial.est.mcap").to_pandas()                   # accuracy per sensor and estimate

The stages as functions of paths and options: :mod:`toolkit.pipeline`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

__all__ = ["__version__", "estimate", "evaluate", "read"]

if TYPE_CHECKING:
    from toolkit.api import estimate, evaluate, read


def __getattr__(name: str) -> Any:
    # The API is imported on first use, so that `import toolkit` (the command line, say) stays light.
    if name in ("estimate", "evaluate", "read"):
        from toolkit import api

        return getattr(api, name)
    raise AttributeError(f"module 'toolkit' has no attribute {name!r}")
