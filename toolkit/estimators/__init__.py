"""Orientation estimators (one module each) and their registry (:mod:`toolkit.estimators.registry`)."""
