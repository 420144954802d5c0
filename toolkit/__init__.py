"""gyrofree: long-term human motion capture with accelerometers and magnetometers.

Notebook API::

    import toolkit
    rec = toolkit.read("trial.mcap")            # arrays per sensor
    q = toolkit.estimate("seed", acc, mag, fs)  # (N, 4) quaternions, sensor -> ENU
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__", "estimate", "read"]


def read(path, **kw):  # noqa: ANN001, ANN201 - re-exported with full signature below
    """Read an archive into arrays per sensor; see :func:`toolkit.api.read`."""
    from toolkit.api import read as _read

    return _read(path, **kw)


def estimate(name, acc, mag, fs, gyr=None, **params):  # noqa: ANN001, ANN201
    """Estimate orientation with a registered estimator; see :func:`toolkit.api.estimate`."""
    from toolkit.api import estimate as _estimate

    return _estimate(name, acc, mag, fs, gyr=gyr, **params)
