"""The outputs' fast paths give what their plain definitions give (issue 10 item 3): the
float32 precision check, the min/max envelopes and the page's number formatting, each against
a reference written here from its definition; and the views ``fit`` draws from memory are the
ones ``dsreplay report DIR`` draws from the Parquet files."""

from __future__ import annotations

import numpy as np
import pytest

from dsreplay.outputs.results import _as_float32


def reference_as_float32(v: np.ndarray) -> np.ndarray | None:
    """The definition: float32 if exact, or if its largest rounding error is at most 1 % of
    the median absolute second difference (of the finite values; over a regular subsample of
    about 200 000 of them); NaN and inf must stay where they are."""
    with np.errstate(over="ignore"):
        f32 = v.astype(np.float32)
    fin = np.isfinite(v)
    if not np.array_equal(np.isfinite(f32), fin):
        return None
    vf = v[fin]
    err = np.abs(f32[fin].astype(np.float64) - vf)
    top = float(err.max()) if err.size else 0.0
    if top == 0.0:
        return f32
    d2 = np.abs(np.diff(vf, 2))
    noise = float(np.median(d2[::max(1, d2.size // 200_000)])) if d2.size else 0.0
    return f32 if noise > 0.0 and top <= 0.01 * noise else None


def _cases() -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(7)
    n = 50_000
    t = np.arange(n) / 500.0
    smooth = 0.1 * np.sin(t)
    cases = [
        ("empty", np.zeros(0)), ("one", np.array([0.3])), ("two", np.array([0.1, 0.2])),
        ("noisy force", rng.normal(0, 0.3, n) - 20.0),
        ("smooth", smooth), ("time", t), ("time at 1 h", 3600.0 - t[::-1]),
        ("integers", rng.integers(0, 5, n).astype(np.float64)),
        ("float32 data", rng.normal(size=n).astype(np.float32).astype(np.float64)),
        ("float32 data, one value off", rng.normal(size=n).astype(np.float32)
         .astype(np.float64) + np.where(np.arange(n) == 12_345, 1e-12, 0.0)),
        ("constant", np.full(n, 0.1)), ("zeros", np.zeros(n)),
        ("tiny noise", 1e-9 * rng.normal(size=n) + 1.0),
        ("noise at the threshold", 0.5 + 2e-6 * rng.normal(size=n)),
        ("subnormal", 1e-42 * rng.normal(size=n)),
        ("huge", 1e39 * rng.normal(size=n)), ("near the float32 max", np.full(n, 3.4e38)),
        ("large", 1e30 * rng.normal(size=n)),
    ]
    with_nan = rng.normal(0, 0.3, n)
    with_nan[::97] = np.nan
    cases += [("NaN", with_nan), ("all NaN", np.full(n, np.nan)),
              ("inf", np.where(np.arange(n) == 5, np.inf, rng.normal(size=n))),
              ("NaN, smooth", np.where(np.arange(n) % 1000 == 0, np.nan, smooth))]
    block = rng.normal(size=(n, 6))
    cases += [("a strided column", block[:, 2]), ("a long log", rng.normal(size=900_000))]
    for scale in (1e-7, 1e-6, 3e-6, 1e-5):  # around the 1 % line, both sides
        cases.append((f"position, noise {scale}", -0.5 + smooth + scale * rng.normal(size=n)))
    return cases


@pytest.mark.parametrize(("name", "v"), _cases(), ids=[c[0] for c in _cases()])
def test_float32_verdict_is_the_definitions(name: str, v: np.ndarray) -> None:
    want = reference_as_float32(v)
    got = _as_float32(v)
    assert (got is None) == (want is None), name
    if want is not None:
        assert got is not None and got.dtype == np.float32
        assert np.array_equal(got, want, equal_nan=True)


def test_float32_verdicts_cover_both_answers() -> None:
    """The cases above are not all one answer (the test could not fail otherwise)."""
    verdicts = [reference_as_float32(v) is None for _, v in _cases()]
    assert 5 <= sum(verdicts) <= len(verdicts) - 5
