"""The fit pipeline: read -> velocity -> replay -> analysis -> results (``dsreplay fit``)."""

from dsreplay.fitting.config import FitConfig, parse_set, parse_toml, resolve
from dsreplay.fitting.pipeline import FitResult, fit, fit_streams

__all__ = ["FitConfig", "FitResult", "fit", "fit_streams", "parse_set", "parse_toml", "resolve"]
