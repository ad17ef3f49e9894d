"""``imu.validate``'s quick path (a few passes on every batch) against the exact checks it
stands in for: the same batches refused, with the same message."""

import numpy as np
import pytest

from aligner.errors import BadInputError
from aligner.imu import ImuBatch, validate

G = 9.80665


def _reference(t, gyro, accel, g=G):
    """The checks written out one by one (validate before its quick path)."""
    for name, arr in (("t", t), ("gyro", gyro), ("accel", accel)):
        if not np.all(np.isfinite(arr)):
            return f"{int(np.sum(~np.isfinite(arr)))} non-finite"
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        return "not strictly increasing"
    fmag = float(np.median(np.linalg.norm(accel, axis=1)))
    if not 0.5 * g < fmag < 1.5 * g:
        return "median |specific force|"
    if float(np.median(np.linalg.norm(gyro, axis=1))) > 10.0:
        return "median |gyro|"
    return None


def _outcome(t, gyro, accel):
    try:
        validate(ImuBatch(t, gyro, accel))
    except BadInputError as exc:
        return str(exc)
    return None


def _batch(rng, n):
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, n))
    gyro = rng.normal(0, 0.01, (n, 3))
    accel = rng.normal(0, 0.05, (n, 3)) + [0.0, 0.0, -G]
    return t, gyro, accel


def _spoil(rng, t, gyro, accel):
    k = int(rng.integers(0, 12))
    i = int(rng.integers(0, len(t)))
    if k == 0:
        gyro[i, int(rng.integers(0, 3))] = np.nan
    elif k == 1:
        accel[i, int(rng.integers(0, 3))] = rng.choice([np.inf, -np.inf])
    elif k == 2:
        t[i] = np.nan
    elif k == 3 and i > 0:
        t[i] = t[i - 1]  # a repeated stamp
    elif k == 4:
        accel /= G  # in g
    elif k == 5:
        accel *= 1000.0 / G  # milli-g read as m/s^2
    elif k == 6:
        gyro *= 57.3 * 30  # deg/s read as rad/s, turning
    elif k == 7:
        accel[: len(t) // 2 + 1] *= 0.49  # most samples short of g: the median too
    elif k == 8:
        accel[: len(t) // 3] *= 1.6  # a third beyond 1.5 g: the median is still fine
    elif k == 9:
        gyro[: len(t) // 3] = 11.0  # a third spinning: the median is still fine
    elif k == 10:
        accel[i] = 1e308  # finite, but the sum overflows
    return t, gyro, accel


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # (the 1e308 batches overflow in the norms)
def test_the_quick_path_refuses_exactly_what_the_exact_checks_refuse():
    rng = np.random.default_rng(11)
    seen = set()
    for _ in range(1500):
        n = int(rng.integers(1, 60))
        t, gyro, accel = _spoil(rng, *_batch(rng, n))
        ref = _reference(t, gyro, accel)
        got = _outcome(t, gyro, accel)
        if ref is None:
            assert got is None, got
        else:
            assert got is not None and ref in got, (ref, got)
        seen.add(ref)
    # every kind of refusal was exercised, and so were batches that pass
    assert {None, "not strictly increasing", "median |specific force|", "median |gyro|"} <= seen
    assert any(r and "non-finite" in r for r in seen)


@pytest.mark.parametrize("scale", [0.5000001, 1.4999999])
def test_a_median_just_inside_the_bounds_passes(scale):
    t = np.arange(1, 11) * 1e-3
    accel = np.tile([0.0, 0.0, -G * scale], (10, 1))
    assert _outcome(t, np.zeros((10, 3)), accel) is None


def test_a_slice_of_a_batch_is_the_batch_built_from_the_sliced_arrays():
    # __getitem__ builds the part without the constructor's checks: every field carried
    import dataclasses

    rng = np.random.default_rng(3)
    b = ImuBatch(np.arange(10.0), rng.normal(size=(10, 3)), rng.normal(size=(10, 3)), rng.normal(size=(10, 3)),
                 accel_lsb=1e-3, gyro_lsb=2e-4, meta={"source": "x"})
    mask = rng.random(10) < 0.5
    for sl in (slice(2, 7), slice(None, None, 3), mask):
        part = b[sl]
        ref = ImuBatch(b.t[sl], b.gyro[sl], b.accel[sl], b.mag[sl], b.accel_lsb, b.gyro_lsb, b.meta)
        for f in dataclasses.fields(ImuBatch):
            x, y = getattr(part, f.name), getattr(ref, f.name)
            assert (np.array_equal(x, y) if isinstance(y, np.ndarray) else x == y), f.name
