"""Pytest fixtures for plugin authors (registered as the ``subta`` pytest plugin)."""

from __future__ import annotations
