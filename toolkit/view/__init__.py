"""Rerun views of gyrofree archives: signals, orientations, body, error timelines, overview, blueprint.

>>> from toolkit.view import write_rrd
>>> write_rrd(["trial.mcap"], "trial.rrd")          # doctest: +SKIP

Importing the package loads :class:`ViewOptions` only; the viewer itself (and Rerun, ~0.8 s of imports)
loads on first use of :class:`ViewSession`, :func:`write_rrd` or :func:`write_rrds`.
"""

from typing import Any

from toolkit.view.options import ViewOptions

__all__ = ["ViewOptions", "ViewSession", "write_rrd", "write_rrds"]


def __getattr__(name: str) -> Any:
    if name in ("ViewSession", "write_rrd", "write_rrds"):
        from toolkit.view import session

        return getattr(session, name)
    raise AttributeError(f"module 'toolkit.view' has no attribute {name!r}")
