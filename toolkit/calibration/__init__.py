"""Sensor calibration fitted from a recording itself (:mod:`toolkit.calibration.mag`: magnetometer)."""
