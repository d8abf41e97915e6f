"""dsreplay: offline replay and analysis of human-guided DS adaptation.

Implements the method of "From Human Physical Interaction To Online Motion Adaptation Using
Parameterized Dynamical Systems": a robot follows a parameterized dynamical system
f(x; theta) and adapts theta by gradient descent on the velocity tracking error (Eqs. 4-7).

Layers, each importing only those before it::

    readers -> streams -> velocity -> ds -> adaptation -> analysis -> sim -> outputs

The public API (imported lazily, so ``import dsreplay`` and ``dsreplay --help`` stay fast)::

    from dsreplay import fit, load_results
    res = fit("log.mcap")            # a typed dsreplay.outputs.contract.Results
    res = load_results("reports/x")  # the same, from a result folder's results.json
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

__all__ = ["Results", "__version__", "fit", "load_results"]

if TYPE_CHECKING:
    from pathlib import Path

    from dsreplay.outputs.contract import Results


def fit(path: str | Path, **options: Any) -> Results:
    """Replay and analyse one log (the options of :func:`dsreplay.fitting.fit`: ``task``,
    ``config_layers``, ``sets``, ...) and return its results as the typed contract.
    :func:`dsreplay.fitting.fit` gives the full ``FitResult`` (streams, replay, analysis)."""
    from dsreplay.fitting import fit as run_fit
    from dsreplay.outputs.contract import from_json
    from dsreplay.outputs.results import results_json

    return from_json(results_json(run_fit(path, **options).results))


def load_results(path: str | Path) -> Results:
    """results.json of a result folder (or the file) as the typed contract."""
    from dsreplay.outputs.contract import load_results as load

    return load(path)


def __getattr__(name: str) -> Any:
    if name == "Results":
        from dsreplay.outputs.contract import Results

        return Results
    raise AttributeError(f"module 'dsreplay' has no attribute {name!r}")
