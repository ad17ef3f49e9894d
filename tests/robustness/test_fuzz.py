"""Fuzzing the decode path: bytes -> frames -> samples -> estimator input. No exception
escapes, counts stay consistent, memory stays bounded (issue 7). A longer run on demand:
``ALIGNER_FUZZ_EXAMPLES=20000 pytest tests/robustness/test_fuzz.py``."""

import os

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mv  # noqa: E402

from aligner.earth import Site  # noqa: E402
from aligner.fine import Aiding  # noqa: E402
from aligner.sensor import SensorModel  # noqa: E402
from aligner.service.session import Session, SessionOptions  # noqa: E402
from drivers.decode import StreamAssembler  # noqa: E402
from drivers.links import LoopbackLink  # noqa: E402

N = int(os.environ.get("ALIGNER_FUZZ_EXAMPLES", "150"))
ENC = mv.MAVLink(None, srcSystem=1, srcComponent=1)


def _frames(n=40, t0_us=0):
    out = []
    for k in range(n):
        out.append(mv.MAVLink_highres_imu_message(t0_us + k * 10000, 0.01, -0.02, -9.79, 1e-4, 0, 0, 0.2, 0, 0.4,
                                                  0, 0, 0, 0, 0x1FF, 0).pack(ENC))
        out.append(mv.MAVLink_scaled_imu_message(t0_us // 1000 + k * 10, 1, -2, -998, 0, 0, 0, 200, 0, 400, 0).pack(ENC))
        out.append(mv.MAVLink_raw_imu_message(t0_us + k * 10000, 1, -2, -998, 0, 0, 0, 200, 0, 400, 0, 0).pack(ENC))
    return out


VALID = b"".join(_frames())


def _pipeline(chunks):
    """Bytes through a link's parser, the assembler and a session; returns the link."""
    link = LoopbackLink(queue_size=64)
    asm = StreamAssembler()
    sens = SensorModel("f", 1e-3, 1e-4, 1e-3, 1e-4)
    sess = Session(Site(45.0, 0.0, 0.0), sens, Aiding(), SessionOptions(coarse_s=1.0))
    for c in chunks:
        link.feed(c)
        while link.queued():
            _, m = link.get_nowait()
            asm.add(m)
        for key in list(asm.counts):
            b = asm.take(key)
            if b is not None and key.message == "HIGHRES_IMU":
                sess.feed(b)
    sess.finish()
    assert link.queued() <= 64
    assert all(len(v) == 0 for v in asm._rows.values())  # nothing accumulates once taken
    return link


@settings(max_examples=N, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(min_size=0, max_size=300), max_size=20))
def test_random_bytes_never_raise(chunks):
    link = _pipeline(chunks)
    assert link.stats.bytes_in == sum(len(c) for c in chunks)


@settings(max_examples=N, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, len(VALID) - 1), st.integers(0, 255)), max_size=30),
       st.lists(st.integers(1, len(VALID) - 1), max_size=5))
def test_mutated_valid_frames_never_raise_and_intact_frames_mostly_get_through(flips, cuts):
    d = bytearray(VALID)
    for i, v in flips:
        d[i] = v
    bounds = [0, *sorted(set(cuts)), len(d)]
    link = _pipeline([bytes(d[a:b]) for a, b in zip(bounds[:-1], bounds[1:])])
    # each flipped byte can spoil at most the frame it is in and, as a false header, the
    # next few (pymavlink's parser resyncs on the next start byte); the rest must arrive
    n_frames = 120
    assert link.stats.messages + link.dropped >= n_frames - 6 * len(flips) - 2 * len(cuts)


def test_nan_in_every_field_is_dropped_not_raised():
    frames = [mv.MAVLink_highres_imu_message(k * 10000, *(np.nan,) * 6, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0).pack(ENC)
              for k in range(50)]
    link = LoopbackLink()
    link.feed(b"".join(frames))
    asm = StreamAssembler()
    while link.queued():
        asm.add(link.get_nowait()[1])
    (key,) = asm.nonfinite
    assert asm.nonfinite[key] == 50 and asm.take(key) is None
