"""Exports of archives to flat tables."""
