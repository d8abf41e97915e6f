"""The outputs' fast paths give what their plain definitions give (issue 10 item 3): the
float32 precision check, the min/max envelopes and the page's number formatting, each against
a reference written here from its definition; and the views ``fit`` draws from memory are the
ones ``dsreplay report DIR`` draws from the Parquet files."""

from __future__ import annotations

from pathlib import Path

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


# -- min/max envelopes ------------------------------------------------------------------------

def reference_fixed_envelope(t: np.ndarray, values: np.ndarray, k: int
                             ) -> tuple[np.ndarray, np.ndarray]:
    """The recording's envelope by numpy's argmin/argmax over (bucket, column, sample)."""
    v = np.asarray(values, dtype=np.float64)
    v2 = v.reshape(v.shape[0], -1)
    n, c = v2.shape
    nb = n // k if k >= 3 else 0
    if nb == 0:
        return t, v
    body = v2[: nb * k].reshape(nb, k, c).transpose(0, 2, 1)
    nan = np.isnan(body)
    i_min = np.where(nan, np.inf, body).argmin(axis=2)
    i_max = np.where(nan, -np.inf, body).argmax(axis=2)
    first = np.take_along_axis(body, np.minimum(i_min, i_max)[..., None], 2)[..., 0]
    second = np.take_along_axis(body, np.maximum(i_min, i_max)[..., None], 2)[..., 0]
    out = np.empty((2 * nb, c))
    out[0::2], out[1::2] = first, second
    tb = t[: nb * k].reshape(nb, k)
    tt = np.empty(2 * nb)
    tt[0::2], tt[1::2] = tb[:, 0], tb[:, -1]
    out = np.concatenate([out, v2[nb * k:]])
    return np.concatenate([tt, t[nb * k:]]), (out if v.ndim == 2 else out[:, 0])


def reference_page_envelope(t: np.ndarray, y: np.ndarray, max_points: int
                            ) -> tuple[np.ndarray, np.ndarray]:
    """The page's envelope by numpy's argmin/argmax over padded buckets (finite values)."""
    n = t.shape[0]
    if n <= max_points:
        return t, y
    buckets = max(1, max_points // 2)
    edges = np.linspace(0, n, buckets + 1).astype(np.int64)
    size = int(np.max(np.diff(edges)))
    idx = edges[:-1, None] + np.arange(size)[None, :]
    valid = idx < edges[1:, None]
    idx = np.minimum(idx, n - 1)
    vals = y[idx]
    ok = valid & np.isfinite(vals)
    imin = idx[np.arange(buckets), np.argmin(np.where(ok, vals, np.inf), axis=1)]
    imax = idx[np.arange(buckets), np.argmax(np.where(ok, vals, -np.inf), axis=1)]
    order = np.stack([np.minimum(imin, imax), np.maximum(imin, imax)], axis=1).ravel()
    return t[order], y[order]


def _series() -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(3)
    n = 20_003  # a partial last bucket
    noisy = rng.normal(size=(n, 3))
    holes = noisy.copy()
    holes[rng.random((n, 3)) < 0.3] = np.nan
    holes[100:140] = np.nan  # whole buckets of NaN
    steps = np.repeat(rng.integers(0, 3, n // 7 + 1), 7)[:n].astype(np.float64)  # ties
    infs = noisy.copy()
    infs[::13, 0], infs[5::17, 1] = np.inf, -np.inf
    infs[200:230, 2] = np.inf
    return [("noisy", noisy), ("NaN holes", holes), ("ties", np.column_stack([steps] * 2)),
            ("inf", infs), ("one column", noisy[:, 0]), ("constant", np.ones((n, 2)))]


@pytest.mark.parametrize(("name", "v"), _series(), ids=[s[0] for s in _series()])
@pytest.mark.parametrize("k", [3, 10, 25])
def test_recording_envelope_is_the_argmin_argmax_one(name: str, v: np.ndarray, k: int) -> None:
    from dsreplay.outputs.rerun_rec import envelope

    t = np.arange(v.shape[0]) / 500.0
    tt, out = envelope(t, v, k)
    want_t, want = reference_fixed_envelope(t, v, k)
    assert np.array_equal(tt, want_t)
    assert out.shape == want.shape and np.array_equal(out, want, equal_nan=True), name


@pytest.mark.parametrize(("name", "v"), _series(), ids=[s[0] for s in _series()])
@pytest.mark.parametrize("k", [1, 3, 10])
def test_recording_envelope_block_tells_if_all_is_finite(name: str, v: np.ndarray,
                                                         k: int) -> None:
    """The envelope's pass over a block says whether every value of it is finite (the force's
    NaN check rides on it): as ``np.isfinite(v).all()``; its values are :func:`envelope`'s."""
    from dsreplay.outputs.rerun_rec import envelope, envelope_block

    v2 = v.reshape(v.shape[0], -1)
    values, finite = envelope_block(v2, k)
    assert finite == bool(np.isfinite(v2).all()), name
    _, want = envelope(np.arange(v2.shape[0]) / 500.0, v2, k)
    assert np.array_equal(values, want, equal_nan=True)
    one = v2.copy()
    one[-1, 0] = np.nan  # in the partial last bucket (or, k = 1, anywhere)
    assert not envelope_block(one, k)[1]


@pytest.mark.parametrize(("name", "v"), _series(), ids=[s[0] for s in _series()])
@pytest.mark.parametrize("k", [10, 25])
def test_recording_envelope_of_whole_buckets(name: str, v: np.ndarray, k: int) -> None:
    """No partial last bucket (an hour at 500 Hz in 10-sample buckets): the envelope and its
    finite flag are the definition's, a NaN in the last bucket included."""
    from dsreplay.outputs.rerun_rec import envelope, envelope_block

    v2 = v.reshape(v.shape[0], -1)[:20_000]
    t = np.arange(v2.shape[0]) / 500.0
    tt, out = envelope(t, v2, k)
    want_t, want = reference_fixed_envelope(t, v2, k)
    assert np.array_equal(tt, want_t) and tt.shape[0] == 2 * (20_000 // k)
    assert out.shape == want.shape and np.array_equal(out, want, equal_nan=True), name
    values, finite = envelope_block(v2, k)
    assert np.array_equal(values, want, equal_nan=True)
    assert finite == bool(np.isfinite(v2).all()), name
    one = v2.copy()
    one[-1, 0] = np.nan
    assert not envelope_block(one, k)[1]


def test_sample_times_of_a_clock_from_zero_are_the_clock() -> None:
    """The views' sample times are t - t[0] bit for bit: the clock itself (read-only, no
    copy, the streams' own array left writable) when it starts at +0.0, else subtracted
    (-0.0 included: -0.0 - -0.0 is +0.0)."""
    from dsreplay.outputs.html_report import sample_times
    from dsreplay.streams.series import Streams

    rng = np.random.default_rng(5)
    for t0 in (0.0, -0.0, 12.5, -3.0):
        t = t0 + np.cumsum(rng.uniform(1e-3, 3e-3, 1000)) - (
            0.0 if t0 else np.cumsum(rng.uniform(1e-3, 3e-3, 1000))[0])
        t[0] = t0
        s = Streams(t, rng.normal(size=(1000, 3)), rng.normal(size=(1000, 6)))
        ts = sample_times(s)
        want = t - t[0]
        assert ts.tobytes() == want.tobytes(), t0
        assert not ts.flags.writeable and s.t.flags.writeable
        assert np.shares_memory(ts, s.t) == (t0 == 0.0 and not np.signbit(t0))
    assert sample_times(s) is sample_times(s)  # once per streams


@pytest.mark.parametrize(("name", "v"), _series(), ids=[s[0] for s in _series()])
@pytest.mark.parametrize("max_points", [100, 5000, 7001])
def test_page_envelope_is_the_argmin_argmax_one(name: str, v: np.ndarray,
                                                max_points: int) -> None:
    from dsreplay.outputs.html_report import envelope

    y = np.ascontiguousarray(v.reshape(v.shape[0], -1)[:, -1])
    t = np.arange(y.size) / 500.0
    tt, out = envelope(t, y, max_points)
    want_t, want = reference_page_envelope(t, y, max_points)
    assert np.array_equal(tt, want_t)
    assert np.array_equal(out, want, equal_nan=True), name


@pytest.mark.parametrize(("name", "v"), _series(), ids=[s[0] for s in _series()])
@pytest.mark.parametrize("max_points", [100, 7001, 30_000])
def test_page_envelopes_of_a_block_are_each_columns(name: str, v: np.ndarray,
                                                    max_points: int) -> None:
    """The page's envelopes of a block's columns in one pass keep, per column, the samples
    the argmin/argmax reference keeps (None when every sample stays)."""
    from dsreplay.outputs.html_report import envelope_orders

    v2 = v.reshape(v.shape[0], -1)
    t = np.arange(v2.shape[0]) / 500.0
    orders = envelope_orders(v2, max_points)
    if v2.shape[0] <= max_points:
        assert orders is None
        return
    assert orders is not None and len(orders) == v2.shape[1]
    for j, order in enumerate(orders):
        want_t, want = reference_page_envelope(t, np.ascontiguousarray(v2[:, j]), max_points)
        assert np.array_equal(t[order], want_t), (name, j)
        assert np.array_equal(v2[order, j], want, equal_nan=True), (name, j)


# -- the page's numbers -----------------------------------------------------------------------

@pytest.mark.parametrize("numbers", ["compiled", "python"])
def test_page_numbers_are_printf_g_with_null(numbers: str, monkeypatch: pytest.MonkeyPatch
                                             ) -> None:
    from dsreplay.outputs import html_report
    from dsreplay.outputs.html_report import num_array

    monkeypatch.setattr(html_report, "NUMBERS", numbers)
    rng = np.random.default_rng(5)
    v = np.concatenate([rng.normal(size=500) * 10.0 ** rng.integers(-12, 12, 500),
                        [0.0, -0.0, 1e300, -1e-300, 5e-324, np.nan, np.inf, -np.inf, 123456.5,
                         1234567.0, -2.5e-7]])
    for digits in (3, 6, 7):
        want = [("null" if not np.isfinite(x) else format(float(x), f".{digits}g")) for x in v]
        assert str(num_array(v, digits)) == "[" + ",".join(want) + "]"
    assert str(num_array(np.zeros(0))) == "[]"
    assert str(num_array(np.full(3, np.nan))) == "[null,null,null]"


def test_page_json_is_jsons() -> None:
    """The page's figure data (to_json) is json.dumps' text with the numbers as num_array
    writes them, made safe inside <script>: strings of every kind, keys, nesting."""
    import json

    from dsreplay.outputs.html_report import num_array, to_json

    spec = {"title": 'Θ* "band" </script><!-- & \\ \u2028', "x": [1, 2.5, True, None, "ü"],
            "nested": {"k": ({"deep": ["a", -0.0, 1e-300]},), 7: "int key"},
            "v": np.array([0.5, np.nan]), "s": np.float32(0.25), "inf": float("inf")}
    plain = {**spec, "v": "@V@", "s": 0.25, "inf": None}
    want = json.dumps(plain, separators=(",", ":")).replace(
        '"@V@"', str(num_array(spec["v"])))
    want = want.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    assert to_json(spec) == want


def _hard_numbers(rng: np.random.Generator, p: int) -> np.ndarray:
    """Values whose ``%.{p}g`` is easy to get wrong: ties of the p-th digit ((N + 1/2) 10^-k,
    exact where a float holds them) and their neighbours, integers and halves, powers of ten
    and their neighbours, rounding up to one more digit (999999.5), signed zeros; and noise
    over the magnitudes the page has."""
    vals = [rng.normal(size=5000) * 10.0 ** rng.uniform(-16, p, 5000)]
    for k in range(12):
        big = rng.integers(10 ** (p - 1), 10 ** p, 500).astype(np.float64)
        tie = (big + 0.5) / 10.0 ** k * 10.0 ** rng.integers(-3, 3, 500)
        vals += [tie, np.nextafter(tie, 0.0), np.nextafter(tie, np.inf)]
    ints = rng.integers(0, 10 ** min(p + 2, 15), 2000).astype(np.float64)
    vals += [ints, ints + 0.5, ints * 0.5, ints * 0.25, -ints * 0.125]
    tens = 10.0 ** np.arange(-16, p)
    vals += [tens, np.nextafter(tens, 0.0), np.nextafter(tens, np.inf), -tens,
             10.0 ** p - np.array([0.5, 0.4999, 0.5001]) * 10.0 ** -np.arange(3),
             np.array([0.0, -0.0, 0.5, 1.5, 2.5, -3.5, np.nan, np.inf, -np.inf])]
    return np.concatenate(vals)


@pytest.mark.parametrize("p", [1, 2, 3, 6, 7, 10, 15])
def test_compiled_page_numbers_are_pythons_g(p: int) -> None:
    """The compiled pass writes, for every value it takes, Python's own ``%.{p}g`` (printf's,
    correctly rounded, ties to even), and leaves the others to Python (False): values of
    10^p and more, or below 10^(p - 23)."""
    from dsreplay.outputs._kernels import format_g

    rng = np.random.default_rng(p)
    v = _hard_numbers(rng, p)
    a = np.abs(v)
    taken = ~np.isfinite(v) | (a == 0.0) | ((a < 10.0 ** p) & (a >= 1.01 * 10.0 ** (p - 23)))
    beyond = v[np.isfinite(v) & ((a >= 10.0 ** p) | ((a > 0.0) & (a < 0.99 * 10.0 ** (p - 23))))]
    assert taken.sum() > 15_000 and beyond.size > 100  # (not a vacuous pass)
    text, ok = format_g(v[taken], p)
    assert ok
    want = ",".join("null" if not np.isfinite(x) else format(float(x), f".{p}g") for x in v[taken])
    assert text.tobytes().decode("ascii") == want
    for x in beyond:
        assert not format_g(np.array([1.0, x]), p)[1], x
    assert not format_g(np.ones(3), 16)[1] and not format_g(np.ones(3), 0)[1]


def test_plane_extremes_are_nanmin_nanmax() -> None:
    import warnings

    from dsreplay.outputs._kernels import nan_extremes

    for name, v in _series():
        v2 = v.reshape(v.shape[0], -1)
        lo, hi = nan_extremes(v2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an all-NaN column: nanmin warns
            want_lo, want_hi = np.nanmin(v2, axis=0), np.nanmax(v2, axis=0)
        assert np.array_equal(lo, want_lo, equal_nan=True), name
        assert np.array_equal(hi, want_hi, equal_nan=True), name
    lo, hi = nan_extremes(np.full((5, 2), np.nan))
    assert np.isnan(lo).all() and np.isnan(hi).all()


@pytest.mark.parametrize("rate", [1.0, 24.9, 25.1, 40.0, 100.0, 333.0, 500.0, 1000.0, 4000.0])
@pytest.mark.parametrize("jitter", [0.0, 0.3, 0.6])
def test_bucket_size_is_the_rounded_median_interval(rate: float, jitter: float) -> None:
    from dsreplay.outputs.rerun_rec import ENVELOPE_S, bucket_size

    rng = np.random.default_rng(int(rate * 10 + jitter * 100))
    d = (1.0 + jitter * rng.uniform(-1, 1, 30_001)) / rate
    d[rng.random(d.size) < 0.01] *= 7.0  # dropped messages
    ts = np.concatenate([[0.0], np.cumsum(d)])
    assert bucket_size(ts) == round(ENVELOPE_S / float(np.median(np.diff(ts))))


def test_bucket_size_near_a_rounding_edge() -> None:
    """Intervals whose median sits on the edge between two bucket sizes."""
    from dsreplay.outputs.rerun_rec import ENVELOPE_S, bucket_size

    edge = ENVELOPE_S / 10.5
    for d in ([edge] * 1001, [edge * (1 - 1e-12)] * 500 + [edge * (1 + 1e-12)] * 501,
              [edge * 0.9] * 500 + [edge * 1.1] * 500):
        ts = np.concatenate([[0.0], np.cumsum(d)])
        assert bucket_size(ts) == round(ENVELOPE_S / float(np.median(np.diff(ts))))
    assert bucket_size(np.zeros(1)) == 0


def test_updates_before_is_searchsorted() -> None:
    from dsreplay.outputs.html_report import updates_before

    rng = np.random.default_rng(11)
    ts = np.cumsum(rng.uniform(0.5, 1.5, 20_000)) * 2e-3
    for tu in (ts[::25] + 1e-3, ts[::7], np.sort(rng.uniform(-1, 50, 900)),  # on samples too
               np.zeros(0), np.array([ts[-1] + 1]), np.array([-5.0, ts[0], ts[0]])):
        assert np.array_equal(updates_before(tu, ts), np.searchsorted(tu, ts, side="right"))
    bad = ts.copy()
    bad[100] = bad[99]  # not increasing: searched
    tu = ts[::25]
    assert np.array_equal(updates_before(tu, bad), np.searchsorted(tu, bad, side="right"))


@pytest.mark.parametrize("kind", ["polishing", "pickplace"])
def test_held_desired_velocity_is_the_tasks(kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The compiled zero-order hold of Theta gives f(x_r; Theta(t)) as the task's own DS
    evaluates it at every sample (Theta of the last update at or before the sample, its mode),
    to rounding: one mode (polishing) and several (pick-and-place), samples before the first
    update, updates between samples, on samples and several at one time."""
    from types import SimpleNamespace

    from dsreplay.ds import make_task
    from dsreplay.outputs import html_report
    from dsreplay.streams import Streams

    task = make_task(kind)
    rng = np.random.default_rng(5)
    n, u, p = 40_000, 1_500, task.p
    t = np.cumsum(rng.uniform(1.5e-3, 2.5e-3, n))
    pos = rng.normal(0.0, 0.3, (n, 3)) + np.array([-0.5, 0.0, 0.2])
    streams = Streams(t, pos, np.zeros((n, 6)), np.zeros((n, 3)), task.axes)
    lo, hi = task.parameters.lower, task.parameters.upper
    theta = lo + (hi - lo) * rng.uniform(0.05, 0.95, (u, p))
    ts = t - t[0]
    tu = np.sort(np.concatenate([rng.uniform(0.3, float(ts[-1]) + 1.0, u - 200),
                                 ts[rng.choice(n, 100)], np.repeat(ts[[7_000, 9_000]], 50)]))
    mode = rng.integers(0, len(task.modes), u)
    result = SimpleNamespace(t=tu, theta=theta, theta0=theta[0] * 0.9 + 0.1 * lo, mode=mode)
    i = np.searchsorted(tu, ts, side="right")
    full = np.vstack([result.theta0, theta])
    modes = np.concatenate([mode[:1], mode])
    want = np.real(task.velocity_modes(streams.x, full[i], modes[i]))
    assert html_report._held_inputs(task, full, modes) is not None
    got = html_report.desired_velocity(task, streams, result)  # type: ignore[arg-type]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    monkeypatch.setattr(html_report, "DESIRED", "task")
    ref = html_report.desired_velocity(task, streams, result)  # type: ignore[arg-type]
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15)
    assert np.abs(want).max() > 0.01 and len(np.unique(modes[i])) == len(task.modes)


def _stored_float32(rng: np.random.Generator, n: int, c: int) -> np.ndarray:
    """(n, c) float32 as the views' lean streams hold it: the rows of a (c, n) array,
    transposed and read-only; noise with NaN, inf and repeated extremes."""
    rows = rng.normal(0.0, 1.0, (c, n)).astype(np.float32)
    rows[:, 100:140] = rows[:, 100:101]  # a flat run: the first of equal extremes counts
    rows[0, ::97] = np.nan
    rows[-1, 5_000:5_400] = np.nan  # whole NaN buckets
    rows[c // 2, 777] = np.inf
    rows[0, 778] = -np.inf
    a = rows.T
    a.flags.writeable = False
    return a


def test_float32_series_give_what_their_widened_float64_gives() -> None:
    """The envelopes, the plane's extremes and the held desired velocity of a float32 series
    (the views' lean streams) are, bit for bit, those of the series widened to float64."""
    from dsreplay.ds import make_task
    from dsreplay.outputs import _kernels as k
    from dsreplay.outputs.html_report import _edges, _held_inputs

    rng = np.random.default_rng(11)
    n = 20_003
    for c in (2, 3):
        lean = _stored_float32(rng, n, c)
        wide = np.ascontiguousarray(lean, dtype=np.float64)
        for got, want in ((k.fixed_bucket_envelope(lean, 10), k.fixed_bucket_envelope(wide, 10)),
                          (k.nan_extremes(lean), k.nan_extremes(wide))):
            assert all(np.asarray(g).tobytes() == np.asarray(w).tobytes()
                       for g, w in zip(got, want, strict=True))
        edges = _edges(n, 500)
        assert np.array_equal(k.edge_bucket_envelope_block(lean, edges),
                              k.edge_bucket_envelope_block(wide, edges))
    assert not k.fixed_bucket_envelope(lean, 10)[1]  # the NaN and inf are seen
    for kind in ("polishing", "pickplace"):
        task = make_task(kind)
        lean = _stored_float32(rng, n, task.dim)
        lean = np.where(np.isfinite(lean), lean, np.float32(0.1))[:, :task.dim] * np.float32(0.3)
        lean.flags.writeable = False
        lean = np.ascontiguousarray(lean.T).T  # strided again, as stored
        lean.flags.writeable = False
        wide = np.ascontiguousarray(lean, dtype=np.float64)
        lo, hi = task.parameters.lower, task.parameters.upper
        full = lo + (hi - lo) * rng.uniform(0.05, 0.95, (60, task.p))
        modes = rng.integers(0, len(task.modes), 60)
        held = _held_inputs(task, full, modes)
        assert held is not None
        kind_i, consts, full_c, modes_c, index = held
        ts = np.arange(n) / 500.0
        tu = np.sort(rng.uniform(0.0, ts[-1], 59))
        out = [np.empty((n, task.dim)) for _ in range(2)]
        for x, o in zip((lean, wide), out, strict=True):
            k.held_velocity(kind_i, consts, x, full_c, ts, tu, modes_c, index, 0, n, o)
        assert out[0].tobytes() == out[1].tobytes() and np.abs(out[1]).max() > 0.01, kind


@pytest.mark.parametrize("desired", ["held", "task"])
def test_desired_velocity_of_lean_streams_is_the_widened_ones(
        desired: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """f(x_r; Theta(t)) of a lean Streams (x: a float32 view as stored) is, bit for bit, that of
    the Streams widened to float64, on the compiled hold and on Task.velocity (a DS of one's
    own takes that path)."""
    from types import SimpleNamespace

    from dsreplay.ds import make_task
    from dsreplay.outputs import html_report
    from dsreplay.outputs.folder import _lean_drawn
    from dsreplay.streams import Streams

    monkeypatch.setattr(html_report, "DESIRED", desired)
    rng = np.random.default_rng(9)
    for kind in ("polishing", "pickplace"):
        task = make_task(kind)
        n, u = 30_001, 400
        t = np.arange(n) / 500.0
        pos = _stored_float32(rng, n, 3)
        pos = (np.nan_to_num(pos.T, posinf=0.0, neginf=0.0) * np.float32(0.2)).T
        pos.flags.writeable = False
        lean = Streams(t, pos, _stored_float32(rng, n, 6), _stored_float32(rng, n, 3),
                       task.axes)
        _lean_drawn(lean)
        wide = Streams(t, np.ascontiguousarray(pos, dtype=np.float64), lean.wrench,
                       lean.velocity, task.axes)
        lo, hi = task.parameters.lower, task.parameters.upper
        theta = lo + (hi - lo) * rng.uniform(0.05, 0.95, (u, task.p))
        result = SimpleNamespace(t=np.sort(rng.uniform(0.0, t[-1], u)), theta=theta,
                                 theta0=theta[0], mode=rng.integers(0, len(task.modes), u))
        assert lean.x.dtype == np.float32 and wide.x.dtype == np.float64
        got = html_report.desired_velocity(task, lean, result)  # type: ignore[arg-type]
        want = html_report.desired_velocity(task, wide, result)  # type: ignore[arg-type]
        assert got.tobytes() == want.tobytes() and np.abs(want).max() > 0.01, kind


def test_lean_streams_are_views_and_the_widened_streams_values() -> None:
    """A lean Streams (float32 blocks as stored): x and xdot are read-only float32 views of
    the DS axes (a run of columns, or not: x and z), force_norm the float64 streams' own."""
    from dsreplay.outputs.folder import NORM_ROWS, _lean_drawn
    from dsreplay.streams import Streams

    rng = np.random.default_rng(3)
    n = 2 * NORM_ROWS + 17  # chunks of the force's norm, and a partial one
    t = np.arange(n) / 500.0
    pos, vel, wrench = (_stored_float32(rng, n, c) for c in (3, 3, 6))
    for axes in (("x", "y"), ("x", "z"), ("y", "z"), ("x", "y", "z")):
        lean = Streams(t, pos, wrench, vel, axes)
        _lean_drawn(lean)
        wide = Streams(t, *(np.ascontiguousarray(a, dtype=np.float64)
                            for a in (pos, wrench, vel)), axes)
        for name in ("x", "xdot"):
            a, b = getattr(lean, name), getattr(wide, name)
            assert a.dtype == np.float32 and not a.flags.writeable, (axes, name)
            assert np.shares_memory(a, pos if name == "x" else vel) == (axes != ("x", "z"))
            assert a.astype(np.float64).tobytes() == b.tobytes(), (axes, name)
        assert lean.force_norm.tobytes() == wide.force_norm.tobytes()
        assert np.isnan(wrench[:, :3]).any()  # the definition's branch for NaN


def test_columns_of_one_array_are_checked_as_each_alone() -> None:
    """stored_columns checks the columns of one 2-D array in one pass: the same verdicts."""
    from dsreplay.outputs.results import stored_columns

    rng = np.random.default_rng(2)
    n = 30_000
    block = np.column_stack([rng.normal(0, 0.3, n), 0.1 * np.sin(np.arange(n) / 500.0),
                             rng.integers(0, 3, n).astype(np.float64), np.full(n, np.nan),
                             rng.normal(size=n).astype(np.float32).astype(np.float64)])
    block[::50, 0] = np.nan
    wide = np.column_stack([block, block])[:, 3:8]  # a view into a wider array
    flat = block.ravel().copy().reshape(n, 5)  # its base: a 1-D buffer (as a log's streams)
    cols = {"a": block[:, 0], "b": block[:, 1], "c": block[:, 2], "d": block[:, 3],
            "e": block[:, 4], "w0": wide[:, 0], "w4": wide[:, 4], "own": block[:, 1].copy(),
            "gate": block[:, 0] > 0, "f1": flat[:, 1], "f2": flat[:, 2],  # two in the middle
            "f4": flat[::-1, 4]}  # the last one, backwards: its own
    got = stored_columns(cols)
    for name, v in cols.items():
        want = reference_as_float32(v) if v.dtype == np.float64 else None
        if want is None:
            assert got[name] is v or np.array_equal(got[name], v), name
        else:
            assert got[name].dtype == np.float32
            assert np.array_equal(got[name], want, equal_nan=True), name
    assert {n for n, v in got.items() if v.dtype == np.float32} == {
        "a", "c", "d", "e", "w0", "w4", "f2", "f4"}
    from dsreplay.outputs.results import _blocks

    spans = {tuple(c for c, _ in cols): b.shape for b, cols in _blocks(cols)}
    assert spans[("f1", "f2")] == (n, 2)  # no wider than the columns it holds


WARM_CHECK = """
import json, sys, tempfile, time
from dsreplay.outputs import _kernels
from dsreplay.outputs.results import finish_results, write_results, write_views
_kernels.warm()
names = ("fixed_bucket_envelope", "edge_bucket_envelope", "nan_extremes", "float32_scan",
         "held_velocity", "edge_bucket_envelope_block", "format_g")
warm = {k: len(getattr(_kernels, k).signatures) for k in names}
from dsreplay.fitting import fit
fr = fit(sys.argv[1])
with tempfile.TemporaryDirectory() as out:
    t0 = time.perf_counter()
    write_results(fr, out, json_file=False)
    write_views(fr, out)
    finish_results(fr, out, t0)
print(json.dumps({"warm": warm, "fit": {k: len(getattr(_kernels, k).signatures)
                                        for k in names}}))
"""


def test_warm_loads_the_kernels_the_outputs_use() -> None:
    """The fit's background warm-up (``_kernels.warm``) loads the outputs' kernels with the
    layouts a fit passes them: writing a fit's outputs adds no signature."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    proc = subprocess.run([sys.executable, "-c", WARM_CHECK,
                           str(root / "datasets" / "polishing.mcap")], cwd=root,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["fit"] == got["warm"], got


def test_long_tables_keep_values_and_the_time_statistics(tmp_path: Path) -> None:
    """A log-rate table (FLOAT_STATS_ROWS rows and more) reads back with pandas and pyarrow
    with every value as stored; its row groups keep t's min/max (and the other non-float
    columns'), not the noisy floats'; a short table keeps all statistics."""
    import pandas as pd
    import pyarrow.parquet as pq

    from dsreplay.outputs.results import FLOAT_STATS_ROWS, write_parquet

    rng = np.random.default_rng(4)
    for n in (FLOAT_STATS_ROWS + 7, 1_000):
        cols = {"t": np.arange(n) / 500.0,
                "fx": rng.normal(size=n).astype(np.float32).astype(np.float64),
                "vx": np.sin(np.arange(n) / 5e4), "gate": rng.random(n) > 0.5}
        path = tmp_path / f"t{n}.parquet"
        write_parquet(cols, path, {"dsreplay.t0": "0.0"})
        back = pd.read_parquet(path)
        for name, v in cols.items():
            assert np.array_equal(back[name].to_numpy(), v), name
        assert back["fx"].dtype == np.float32 and back["vx"].dtype == np.float64
        meta = pq.ParquetFile(path).metadata
        names = [meta.schema.column(j).name for j in range(meta.num_columns)]
        rg = meta.row_group(0)
        has = {name: rg.column(j).is_stats_set for j, name in enumerate(names)}
        long = n >= FLOAT_STATS_ROWS
        assert has == {"t": True, "fx": not long, "vx": not long, "gate": True}, n
        t_stats = rg.column(names.index("t")).statistics
        assert t_stats.min == 0.0 and t_stats.max == cols["t"][rg.num_rows - 1]


def test_streams_table_time_is_seconds_from_the_first_sample() -> None:
    """streams.parquet's t is t - t[0] bit for bit: the streams' own clock when it starts at
    +0.0 (a fit's), else subtracted (-0.0 and an offset clock)."""
    from types import SimpleNamespace

    from dsreplay.adaptation import Hyperparameters
    from dsreplay.outputs.results import streams_columns
    from dsreplay.streams.series import Streams

    rng = np.random.default_rng(9)
    base = np.cumsum(rng.uniform(1e-3, 3e-3, 500))
    for t in (base - base[0], base - base[0] + 7.25, np.r_[-0.0, (base - base[0])[1:]]):
        s = Streams(t, rng.normal(size=(500, 3)), rng.normal(size=(500, 6)))
        fr = SimpleNamespace(streams=s, replay=SimpleNamespace(hyper=Hyperparameters()))
        got = streams_columns(fr)["t"]  # type: ignore[arg-type]
        assert got.tobytes() == (t - t[0]).tobytes()
