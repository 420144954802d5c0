"""Builders and readers of test data shared by several test modules (see ``tests/conftest.py``)."""
