"""Measurement sources: where the loop's measurements come from, chosen by URL."""

from magman.sources.base import Source

__all__ = ["Source"]
