"""Eq. 12's observed rates per eigen-direction (:func:`dsreplay.analysis.pe.direction_rates`):
a number where the deviation from Theta* decays from well outside Theta*'s uncertainty, not
identified (None) where it starts within it.

The deviations come from their own model: d(t) = V (d0 exp(-lambda t)) + noise in known
eigen-directions V of G, with lambda the truth the observed rate must find.
"""

from __future__ import annotations

import numpy as np
import pytest

from dsreplay.analysis.pe import RESOLVED, direction_rates


def _deviation(d0: np.ndarray, rates: np.ndarray, noise: float, seed: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = d0.size
    V, _ = np.linalg.qr(rng.normal(size=(q, q)))
    G = V @ np.diag(np.arange(1.0, q + 1.0)) @ V.T  # eigenvalues 1..q, ascending
    t = np.arange(0.0, 30.0, 0.05)
    dev = (d0[None, :] * np.exp(-rates[None, :] * t[:, None])) @ V.T
    return G, t, dev + rng.normal(0.0, noise, dev.shape)


@pytest.mark.parametrize("seed", range(4))
def test_a_resolved_decay_gives_its_rate(seed: int) -> None:
    q = 3
    rates = np.array([0.1, 0.2, 0.3])
    G, t, dev = _deviation(np.full(q, 0.2), rates, 1e-5, seed)
    out = direction_rates(G, ["p0", "p1", "p2"], t, dev, 0.1, np.full(q, 1e-3))
    for i, r in enumerate(out):
        assert r["observed_rate"] == pytest.approx(rates[i], rel=0.05)
        assert r["ratio"] == pytest.approx(rates[i] / (0.1 * (i + 1)), rel=0.05)
        assert r["observed_note"] is None  # both numbers there: nothing to explain


@pytest.mark.parametrize("seed", range(4))
def test_a_deviation_within_theta_stars_uncertainty_is_not_identified(seed: int) -> None:
    q = 3
    half = np.full(q, 1e-3)
    # every direction starts within RESOLVED half-widths of Theta*: only noise decays there
    G, t, dev = _deviation(np.full(q, 0.5 * RESOLVED * 1e-3), np.full(q, 0.2), 2e-4, seed)
    out = direction_rates(G, ["p0", "p1", "p2"], t, dev, 0.1, half)
    assert all(r["observed_rate"] is None and r["ratio"] is None for r in out)
    assert all(r["observed_note"].startswith("not identified") for r in out)
    assert [r["predicted_rate"] for r in out] == pytest.approx([0.1, 0.2, 0.3])
    # without the half-widths (as before): numbers, whatever the noise made of them
    plain = direction_rates(G, ["p0", "p1", "p2"], t, dev, 0.1)
    assert any(r["observed_rate"] is not None for r in plain)


def test_only_the_unresolved_direction_is_dropped() -> None:
    d0 = np.array([1e-4, 0.3])
    G, t, dev = _deviation(d0, np.array([0.15, 0.15]), 1e-5, 7)
    out = direction_rates(G, ["p0", "p1"], t, dev, 0.1, np.full(2, 1e-3))
    assert out[0]["observed_rate"] is None and out[0]["ratio"] is None
    assert out[1]["observed_rate"] == pytest.approx(0.15, rel=0.05)


def test_each_missing_rate_says_why() -> None:
    """The note names the cause: no updates, a deviation that does not decay (nothing between
    80 % and 5 % of its start), a direction with no predicted rate."""
    G, t, dev = _deviation(np.array([0.2, 0.2]), np.array([0.15, 0.15]), 1e-6, 3)
    none = direction_rates(G, ["p0", "p1"], t[:0], dev[:0], 0.1, np.full(2, 1e-3))
    assert [r["observed_note"] for r in none] == ["no updates in the segment"] * 2
    flat = direction_rates(G, ["p0", "p1"], t, np.tile(dev[:1], (t.size, 1)), 0.1,
                           np.full(2, 1e-3))
    assert all(r["observed_rate"] is None for r in flat)
    assert all(r["observed_note"].startswith("no decay to fit") for r in flat)
    flat_g = np.diag([0.0, 1.0])  # one direction not excited at all
    zero = direction_rates(flat_g, ["p0", "p1"], t, dev, 0.1, np.full(2, 1e-3))
    assert zero[0]["predicted_rate"] == 0.0 and zero[0]["ratio"] is None
    assert zero[0]["observed_note"].startswith("no predicted rate")
    assert zero[1]["observed_note"] is None
