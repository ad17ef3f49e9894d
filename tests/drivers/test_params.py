"""Parameter-write planning: the offsets are the current parameter plus the residual,
only for observable axes of a converged result, and only the gyro offsets."""

import asyncio

import pytest

from aligner import units as u
from drivers.params import ALLOWED, ParamClient, ParamError, plan


def _doc(status="aligned", value=(1.0, -2.0, None), observable=(True, True, False)):
    return {"status": status, "gyro_bias": {"value_dph": list(value), "observable": list(observable),
                                            "sigma_dph": [0.1, 0.1, 5.0]}}


def test_plan_adds_the_residual_to_the_current_offset_for_observable_axes():
    cur = {"INS_GYROFFS_X": 0.01, "INS_GYROFFS_Y": -0.002, "INS_GYROFFS_Z": 0.0}
    steps = plan(_doc(), "ArduPilot", cur)
    assert [s[0] for s in steps] == ["INS_GYROFFS_X", "INS_GYROFFS_Y"]  # z unobservable: untouched
    assert steps[0][2] == pytest.approx(0.01 + 1.0 * u.DPH) and steps[1][2] == pytest.approx(-0.002 - 2.0 * u.DPH)
    px4 = plan(_doc(value=(1.0, 1.0, 1.0), observable=(True,) * 3), "PX4", {n: 0.0 for n in
                                                                             ("CAL_GYRO0_XOFF", "CAL_GYRO0_YOFF", "CAL_GYRO0_ZOFF")})
    assert [s[0] for s in px4] == ["CAL_GYRO0_XOFF", "CAL_GYRO0_YOFF", "CAL_GYRO0_ZOFF"]


@pytest.mark.parametrize("status", ["not_converged", "motion", "link_lost"])
def test_nothing_is_planned_without_a_converged_result(status):
    with pytest.raises(ParamError, match="not aligned"):
        plan(_doc(status=status), "ArduPilot", {})


def test_only_gyro_offsets_are_ever_written():
    assert ALLOWED == {"INS_GYROFFS_X", "INS_GYROFFS_Y", "INS_GYROFFS_Z", "CAL_GYRO0_XOFF", "CAL_GYRO0_YOFF",
                       "CAL_GYRO0_ZOFF"}
    sent = []
    c = ParamClient(sent.append, 1, 1)
    with pytest.raises(ParamError, match="refusing to write INS_ACCOFFS_X"):
        asyncio.run(c.write("INS_ACCOFFS_X", 0.1))
    assert sent == []


def test_a_silent_vehicle_is_retried_then_reported():
    sent = []
    c = ParamClient(sent.append, 1, 1, timeout_s=0.05, retries=2)
    with pytest.raises(ParamError, match="no PARAM_VALUE after 3 tries"):
        asyncio.run(c.read("INS_GYROFFS_X"))
    assert len(sent) == 3 and all(m.get_type() == "PARAM_REQUEST_READ" for m in sent)
