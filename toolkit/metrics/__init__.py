"""Accuracy metrics of orientation estimates against a reference."""
