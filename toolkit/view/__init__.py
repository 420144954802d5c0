"""Rerun views of gyrofree archives: signals, orientations, body, error timelines, overview, blueprint.

>>> from toolkit.view import write_rrd
>>> write_rrd(["trial.mcap"], "trial.rrd")          # doctest: +SKIP
"""

from toolkit.view.session import ViewOptions, ViewSession, write_rrd, write_rrds

__all__ = ["ViewOptions", "ViewSession", "write_rrd", "write_rrds"]
