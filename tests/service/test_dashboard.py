import io
import os
import re
import termios

import pytest
from rich.console import Console

from aligner.service.dashboard import BLOCKS, Dashboard, KeyReader, render, sparkline
from aligner.service.status import PHASE_LABEL, LinkView, Status
from drivers.publish import PHASES

NUMBER = re.compile(r"-?\d+\.\d+")


def make_doc(roll=1.23456, pitch=-2.34567, yaw=123.45678, sigma=(0.012345, 0.013579, 0.32146),
             accel=(251.26, -198.74, -248.21), accel_obs=(True, True, True),
             gyro=(2.00123, 1.49987, 2.51234), gyro_obs=(True, True, True), warnings=()):
    """An ``aligner.result/1`` document as the service fills it (value null where unobservable)."""
    return {
        "schema": "aligner.result/1",
        "status": "aligned",
        "message": "aligned after 300 s of rest",
        "method": "proposed",
        "aiding": ["zupt", "position"],
        "site": {"lat_deg": 34.35, "lon_deg": 58.68, "alt_m": 1100.0, "gravity_m_s2": 9.7946},
        "input": {"source": "udpin:0.0.0.0:14550", "message": "HIGHRES_IMU", "samples": 60000, "rate_hz": 199.7,
                  "duration_s": 300.4, "dropped": 17, "corrupt": 2, "stream": "1/1/HIGHRES_IMU/0",
                  "autopilot": "ArduPilot"},
        "attitude": {"roll_deg": roll, "pitch_deg": pitch, "yaw_deg": yaw, "sigma_deg": list(sigma),
                     "heading_source": "gyrocompass" if yaw is not None else "none"},
        "coarse": {"roll_deg": 1.2, "pitch_deg": -2.3, "yaw_deg": yaw},
        "accel_bias": {"value_ug": [v if o else None for v, o in zip(accel, accel_obs)],
                       "sigma_ug": [12.34, 11.87, 5.123] if all(accel_obs) else [12.34, 1000.0, 5.123],
                       "observable": list(accel_obs)},
        "gyro_bias": {"value_dph": [v if o else None for v, o in zip(gyro, gyro_obs)],
                      "sigma_dph": [0.01234, 0.01111, 0.02345], "observable": list(gyro_obs)},
        "observability": {"attitude": [True, True, yaw is not None], "unobservable_combinations": 0},
        "warnings": list(warnings),
    }


def make_status(phase="fine", doc=None, sysid=1, message="HIGHRES_IMU", rate=199.7, dropped=17, **kw):
    link = LinkView(endpoint="udpin:0.0.0.0:14550", sysid=sysid, compid=1, autopilot="ArduPilot", message=message,
                    rate_hz=rate, dropped=dropped, corrupt=2, since_last_s=0.04, requested="set_message_interval")
    kw.setdefault("heading_sigma_hist", [(0.1 * i, 2.0 * 0.98 ** i) for i in range(300)])
    kw.setdefault("level_sigma_hist", [(0.1 * i, 0.5 * 0.99 ** i) for i in range(300)])
    return Status(phase=phase, progress=0.62, eta_s=42.0, t_vehicle=123.4, rest_s=35.2, method="proposed",
                  doc=make_doc() if doc is None else doc, link=link, **kw)


def screen(renderable):
    console = Console(record=True, width=80, height=24, file=io.StringIO(), force_terminal=True, color_system=None)
    console.print(renderable)
    return console.export_text()


def check_fits(text):
    lines = text.splitlines()
    assert len(lines) <= 24, text
    assert max(len(line) for line in lines) <= 80, text
    return lines


def row(lines, label):
    (line,) = [ln for ln in lines if ln.startswith(label)]
    return line


@pytest.mark.parametrize("phase", PHASES)
def test_every_phase_fits_and_shows_the_state(phase):
    final = "aligned" if phase in ("result", "monitoring") else None
    st = make_status(phase, warnings=["3 samples dropped (overload)"], final_status=final,
                     alignments=2 if phase == "monitoring" else 0)
    lines = check_fits(screen(render(st)))
    text = "\n".join(lines)
    assert PHASE_LABEL[phase] in text
    # the digits the sigma allows: two significant digits of it, the value to the same place
    for pair in ("1.235 ± 0.012", "-2.346 ± 0.014", "123.46 ± 0.32"):
        assert pair in row(lines, "attitude"), pair
    assert "251 ± 12" in row(lines, "accel bias") and "-248.2 ± 5.1" in row(lines, "accel bias")
    assert "2.001 ± 0.012" in row(lines, "gyro bias")
    assert "✓ determined by the data" in text and "unobservable: not separable" in text  # the legend
    assert "HIGHRES_IMU" in text and "199.7 Hz" in text and "dropped 17" in text and "corrupt 2" in text
    assert "udpin:0.0.0.0:14550" in text and "set_message_interval" in text
    assert "62%" in text and "ETA 42 s" in text
    assert "3 samples dropped (overload)" in text
    assert "q quit  r restart" in text
    assert ("alignments 2" in text) == (phase == "monitoring")
    assert ("status aligned" in text) == (final is not None)


def test_no_document_yet_shows_placeholders():
    st = make_status("connecting", doc=None)
    st.doc = None
    st.eta_s = None
    lines = check_fits(screen(render(st)))
    for label in ("attitude", "accel bias", "gyro bias"):
        assert row(lines, label).split()[-3:] == ["--", "--", "--"]
    assert "ETA --" in "\n".join(lines)
    assert "at rest" not in "\n".join(lines)  # no data: stationarity not known


def test_partial_document_shows_placeholders():
    doc = make_doc()
    doc["accel_bias"] = doc["gyro_bias"] = None
    lines = check_fits(screen(render(make_status("coarse", doc=doc))))
    assert "1.235" in row(lines, "attitude")
    assert row(lines, "gyro bias").split()[-3:] == ["--", "--", "--"]


def test_unavailable_yaw_prints_no_number():
    st = make_status("result", doc=make_doc(yaw=None, sigma=(0.012345, 0.013579, 57.3)), final_status="aligned")
    lines = check_fits(screen(render(st)))
    att = row(lines, "attitude")
    assert att.rstrip().endswith("unavailable")
    assert NUMBER.findall(att) == ["1.235", "0.012", "-2.346", "0.014"]
    assert "heading: none" in "\n".join(lines)


def test_unobservable_bias_prints_no_number():
    doc = make_doc(accel_obs=(False, False, True), gyro_obs=(True, True, False))
    lines = check_fits(screen(render(make_status("result", doc=doc, final_status="aligned"))))
    acc, gyr = row(lines, "accel bias"), row(lines, "gyro bias")
    assert acc.count("unobservable") == 2 and NUMBER.findall(acc) == ["-248.2", "5.1"]
    assert "251.3" not in acc and "1000" not in acc
    assert gyr.count("unobservable") == 1 and "2.512" not in gyr
    assert acc.count("✓") == 1 and gyr.count("✓") == 2


def test_moving_and_stale_link():
    st = make_status("fine", moving=True)
    st.link.since_last_s = 3.5
    console = Console(record=True, width=80, height=24, file=io.StringIO(), force_terminal=True, color_system=None)
    console.print(render(st))
    styled = console.export_text(styles=True)
    assert "MOVING" in styled and "at rest" not in styled
    assert re.search(r"\x1b\[[0-9;]*31mlast 3\.5 s ago", styled)
    st.moving, st.link.since_last_s = False, 0.5
    console.print(render(st))
    styled = console.export_text(styles=True)
    assert "at rest (35.2 s)" in styled
    assert "last 0.5 s ago" in styled and not re.search(r"31mlast 0\.5", styled)


def test_three_statuses_show_the_selected_and_a_line_for_the_others():
    a = make_status("fine", sysid=1, doc=make_doc(roll=5.55555, yaw=10.10101))
    b = make_status("result", sysid=2, doc=make_doc(roll=7.77777, yaw=220.22222), final_status="aligned",
                    message="RAW_IMU", rate=50.2, dropped=4)
    c = make_status("coarse", sysid=3, doc=make_doc(roll=9.99999, yaw=330.33333), moving=True)
    c.progress = 0.3
    lines = check_fits(screen(render([a, b, c], selected=1)))
    text = "\n".join(lines)
    assert "7.778" in row(lines, "attitude") and "220.22" in row(lines, "attitude")
    assert "5.556" not in text and "10.101" not in text and "330.33" not in text
    assert "RAW_IMU" in text and "50.2 Hz" in text and "dropped 4" in text
    assert "[2/3]" in text
    (one,) = [ln for ln in lines if ln.startswith("sys 1:")]
    (three,) = [ln for ln in lines if ln.startswith("sys 3:")]
    assert "fine 62%" in one and "coarse 30%" in three and "MOVING" in three
    assert not any(ln.startswith("sys 2:") for ln in lines)


def test_many_statuses_still_fit():
    statuses = [make_status("fine", sysid=i, warnings=[f"warning {k}" for k in range(5)]) for i in range(1, 13)]
    lines = check_fits(screen(render(statuses, selected=4)))
    text = "\n".join(lines)
    assert "more" in text and "sys 5:" not in text and "199.7 Hz" in text


def test_warnings_newest_first_truncated_at_three():
    doc = make_doc(warnings=["heading from the gyrocompass: long wait at this latitude"])
    st = make_status("fine", doc=doc, warnings=["oldest warning", "middle warning", "newest warning " + "x" * 120])
    lines = check_fits(screen(render(st)))
    warns = [ln for ln in lines if ln.startswith("! ")]
    assert len(warns) == 3
    assert warns[0].startswith("! newest warning") and warns[0].endswith("…")
    assert warns[1] == "! middle warning" and warns[2] == "! oldest warning"
    assert "+1 more warnings" in row(lines, "q quit")


def test_sparkline_of_decreasing_sigma():
    hist = [(t, 3.0 * 0.95 ** t) for t in range(120)]
    s = sparkline(hist, width=30)
    assert len(s) == 30 and set(s) <= set(BLOCKS)
    assert s[0] == "█" and s[-1] == "▁"
    assert all(BLOCKS.index(x) >= BLOCKS.index(y) for x, y in zip(s, s[1:]))
    assert sparkline([(0.0, 1.0), (1.0, None), (2.0, float("nan"))]) == "▁"
    assert sparkline([]) == ""
    # a sigma that moves by rounding only (a prior-limited level) is flat, a real change is not
    assert sparkline([(t, 0.0286962525 * (1 + 2.5e-7 * (t % 3))) for t in range(30)]) == "▁" * 30
    assert len(set(sparkline([(t, 0.0287 * (1 + 1e-3 * (t % 3))) for t in range(30)]))) == 3
    lines = screen(render(make_status("fine", heading_sigma_hist=hist))).splitlines()
    heading = row(lines, "heading σ")
    assert set(BLOCKS) & set(heading) and heading.rstrip().endswith(" 0.00670°")  # 3 * 0.95**119, 3 digits


def test_key_reader_without_a_tty_returns_nothing():
    with KeyReader(io.StringIO("qr")) as keys:
        assert keys.read_keys() == ""


def test_key_reader_on_a_tty_reads_without_blocking_and_restores():
    master, slave = os.openpty()
    with os.fdopen(slave, "r") as stream:
        before = termios.tcgetattr(slave)
        keys = KeyReader(stream).start()
        try:
            assert not termios.tcgetattr(slave)[3] & termios.ICANON
            assert keys.read_keys() == ""
            os.write(master, b"qr")
            assert keys.read_keys() == "qr"
        finally:
            keys.stop()
        assert termios.tcgetattr(slave) == before
    os.close(master)


def test_dashboard_draws_live():
    out = io.StringIO()
    console = Console(width=80, height=24, file=out, force_terminal=True, color_system=None)
    with Dashboard(console) as dash:
        dash.update([make_status("fine"), make_status("result", sysid=2, final_status="aligned")], selected=0)
    text = out.getvalue()
    assert "fine alignment" in text and "sys 2: result aligned" in text and "q quit  r restart" in text


def test_eta_in_wall_seconds_and_the_imus_own_rate():
    """A vehicle at 10x: 600 s of vehicle time to go is a minute; the IMU's rate from its
    timestamps beside the arrival rate."""
    st = make_status("fine", rate=1004.9)
    st.eta_s, st.eta_wall_s = 597.0, 59.7
    st.link.imu_rate_hz = 100.0
    text = "\n".join(check_fits(screen(render(st))))
    assert "ETA 60 s" in text and "597" not in text
    assert "100.0 Hz (arriving 1005/s)" in text
    st.eta_wall_s = None  # (a monitor that does not know the pace says whose seconds)
    assert "ETA 597 s vehicle time" in screen(render(st))


def test_w_pages_through_every_warning_in_full():
    from aligner.service.dashboard import warning_pages

    long = [f"warning {i}: " + "a sentence that goes on " * 8 + "to its end." for i in range(9)]
    st = make_status("fine", warnings=long)
    text = screen(render(st))
    assert "w warnings" in text and "+6 more warnings" in text
    pages = warning_pages(list(reversed(long)), 80, 21)
    seen = ""
    for k in range(len(pages)):
        page = check_fits(screen(render(st, warn_page=k)))
        assert f"page {k + 1} of {len(pages)}" in page[0]
        seen += " ".join(ln[2:].strip() for ln in page[1:-1]) + " "
    for w in long:  # each warning whole, on some page, ending with its end
        assert " ".join(w.split()) in " ".join(seen.split()), w
    assert len(pages) > 1


def test_measured_noise_beside_the_profiles_and_marked_well_above_it():
    doc = make_doc(warnings=["w1", "w2", "w3"])
    doc["noise"] = {"gyro_arw_deg_rth": [0.152, 0.1528, None], "accel_vrw_ug_rthz": [9.58, 9.81, 10.17],
                    "profile": {"name": "tactical", "gyro_arw_deg_rth": [0.005] * 3, "accel_vrw_ug_rthz": [10.0] * 3}}
    console = Console(record=True, width=80, height=24, file=io.StringIO(), force_terminal=True)
    console.print(render(make_status(doc=doc), width=80, height=24))
    lines = check_fits(console.export_text(clear=False))
    line = row(lines, "noise")
    assert "gyro 0.153 deg/√h, profile 0.00500" in line and "accel 10.2 µg/√Hz, profile 10.0" in line
    styled = console.export_text(styles=True)
    (noisy,) = [ln for ln in styled.splitlines() if "noise" in ln and "profile" in ln]
    assert "0.153" in noisy and "10.2" in noisy
    assert noisy.index("\x1b[33m") < noisy.index("0.153")  # the gyro's, 30 times its profile, in yellow
    assert noisy.count("\x1b[33m") == 1  # the accelerometer's is its profile's
    doc.pop("noise")
    assert not [ln for ln in screen(render(make_status(doc=doc), width=80, height=24)).splitlines()
                if ln.startswith("noise")]
