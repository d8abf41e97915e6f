"""Aligned time series: the input of the velocity, adaptation and analysis layers."""

from dsreplay.streams.series import Streams

__all__ = ["Streams"]
