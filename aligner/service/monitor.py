"""``aligner monitor``: the operator's view of remote aligners, estimating nothing.

It listens to a link (typically the ground station's, where a companion computer's
headless ``aligner run --daemon`` publishes) and rebuilds each aligner's
:class:`~aligner.service.status.Status` from what it sends: HEARTBEAT (its system and
state), NAMED_VALUE_FLOAT ``ALN_PHASE``/``ALN_PROG``/``ALN_OBS``/``ALN_HSRC``/``ALN_ETA``/
``HDG_SIG``, ATTITUDE_QUATERNION_COV, DEBUG_VECT ``ACCBIAS``/``GYRBIAS``/``ACCSIG``/
``GYRSIG`` and STATUSTEXT (joined by id and chunk). One aligner per system id; the
dashboard shows them side by side, selectable.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np

from drivers.publish import HEADING_SOURCES, PHASES

from .. import units as u
from ..attitude import dcm_to_euler, quat_to_dcm, wrap_360
from .status import LinkView, Status


def _fin(x):
    return None if x is None or not math.isfinite(x) else float(x)


class RemoteAligner:
    """What one remote aligner (one system id) has published."""

    def __init__(self, sysid, compid):
        self.sysid, self.compid = sysid, compid
        self.values: dict = {}
        self.att = None  # (roll, pitch, yaw deg, sigma deg [3])
        self.vec: dict = {}
        self.texts: list[str] = []
        self.guidance: dict | None = None  # the guided turn as published (aligner.service.guidance.from_message)
        self.phases: list[str] = []
        self._chunks: dict = {}
        self.final_status: str | None = None
        self.message: str | None = None
        self.results = 0
        self.last_rx = time.monotonic()
        self.heading_hist: list = []
        self.level_hist: list = []
        self.t0 = time.monotonic()

    def add(self, m):
        self.last_rx = time.monotonic()
        t = m.get_type()
        if t == "NAMED_VALUE_FLOAT":
            name = m.name.decode() if isinstance(m.name, bytes) else m.name
            name = name.rstrip("\x00")
            self.values[name] = m.value
            if name == "ALN_PHASE" and 0 <= int(m.value) < len(PHASES):
                ph = PHASES[int(m.value)]
                if not self.phases or self.phases[-1] != ph:
                    self.phases.append(ph)  # every phase published, however short
                    del self.phases[:-50]
        elif t == "ATTITUDE_QUATERNION_COV":
            C = quat_to_dcm(np.array(m.q, float))
            r, p, y = np.rad2deg(dcm_to_euler(C))
            sig = [math.degrees(math.sqrt(c)) if math.isfinite(c) and c >= 0 else None for c in
                   (m.covariance[0], m.covariance[4], m.covariance[8])]
            self.att = (float(r), float(p), None if sig[2] is None else float(wrap_360(y)), sig)
            now = time.monotonic() - self.t0
            if sig[2] is not None:
                self.heading_hist.append((now, sig[2]))
            if sig[0] is not None and sig[1] is not None:
                self.level_hist.append((now, max(sig[0], sig[1])))
            del self.heading_hist[:-300], self.level_hist[:-300]
        elif t == "DEBUG_VECT":
            name = m.name.decode() if isinstance(m.name, bytes) else m.name
            self.vec[name.rstrip("\x00")] = (m.x, m.y, m.z)
        elif t == "STATUSTEXT":
            self._text(m)

    def _text(self, m):
        text = m.text.decode(errors="replace") if isinstance(m.text, bytes) else m.text
        text = text.rstrip("\x00")
        mid = getattr(m, "id", 0)
        if mid == 0:
            full = text
        else:
            parts = self._chunks.setdefault(mid, {})
            parts[getattr(m, "chunk_seq", 0)] = text
            if len(text) == 50:
                return  # more chunks to come
            full = "".join(parts[k] for k in sorted(parts))
            del self._chunks[mid]
        self.texts.append(full)
        del self.texts[:-50]
        if full.startswith("ALN "):
            from .guidance import from_message

            g = from_message(full[4:], self.guidance)
            if g is not None:
                self.guidance = g
                return
            head, _, rest = full[4:].partition(": ")
            if head in ("aligned", "not_converged", "no_data", "bad_input", "motion", "link_lost", "failed",
                        "interrupted"):
                self.final_status, self.message = head, rest
                self.results += 1

    def doc(self) -> dict:
        """The published state as an ``aligner.result/1``-shaped document."""
        mask = int(self.values.get("ALN_OBS", 0))
        hs = self.values.get("ALN_HSRC")
        src = HEADING_SOURCES[int(hs)] if hs is not None and 0 <= int(hs) < len(HEADING_SOURCES) else "none"
        d = {"schema": "aligner.result/1", "status": self.final_status or "running", "message": self.message,
             "attitude": None, "accel_bias": None, "gyro_bias": None, "warnings": [], "guidance": self.guidance}
        if self.att is not None:
            r, p, y, sig = self.att
            d["attitude"] = {"roll_deg": round(r, 6), "pitch_deg": round(p, 6), "yaw_deg": None if y is None else round(y, 6),
                             "sigma_deg": [None if s is None else round(s, 6) for s in sig], "heading_source": src}
        for key, val, sig, scale, unit, bit0 in (("accel_bias", "ACCBIAS", "ACCSIG", u.UG, "ug", 0),
                                                 ("gyro_bias", "GYRBIAS", "GYRSIG", u.DPH, "dph", 3)):
            if val in self.vec:
                v, s = self.vec[val], self.vec.get(sig, (math.nan,) * 3)
                obs = [bool(mask >> (bit0 + i) & 1) for i in range(3)]
                d[key] = {f"value_{unit}": [(_fin(v[i]) / scale) if obs[i] and _fin(v[i]) is not None else None
                                            for i in range(3)],
                          f"sigma_{unit}": [None if _fin(s[i]) is None else _fin(s[i]) / scale for i in range(3)],
                          "observable": obs}
        return d

    def status(self, endpoint) -> Status:
        ph = self.values.get("ALN_PHASE")
        phase = PHASES[int(ph)] if ph is not None and 0 <= int(ph) < len(PHASES) else "connecting"
        eta = _fin(self.values.get("ALN_ETA"))
        link = LinkView(endpoint=endpoint, sysid=self.sysid, compid=self.compid, autopilot="aligner (remote)",
                        since_last_s=time.monotonic() - self.last_rx, imu_rate_hz=_fin(self.values.get("ALN_IMUHZ")),
                        rate_hz=float("nan"))
        # the aligner's own warnings ("ALN ! ...") and the vehicle's texts, not the phase texts
        warnings = [t[6:] if t.startswith("ALN ! ") else t for t in self.texts
                    if t.startswith("ALN ! ") or not t.startswith("ALN ")]
        return Status(phase=phase, progress=float(self.values.get("ALN_PROG", 0.0)), eta_s=eta,
                      eta_wall_s=_fin(self.values.get("ALN_ETAW")), doc=self.doc(), rest_s=None,
                      heading_sigma_hist=list(self.heading_hist), level_sigma_hist=list(self.level_hist),
                      warnings=list(dict.fromkeys(warnings)), link=link, alignments=self.results,
                      final_status=self.final_status, keys="q quit  tab/1-9 select")


class Monitor:
    """Listen on ``url`` and keep a :class:`RemoteAligner` per system id."""

    def __init__(self, url, key=None, allow_unsigned=False):
        self.url = url
        self.key = key
        self.allow_unsigned = allow_unsigned
        self.aligners: dict[int, RemoteAligner] = {}

    def add(self, m):
        t = m.get_type()
        sysid, compid = m.get_srcSystem(), m.get_srcComponent()
        if t == "HEARTBEAT":
            if m.type == 18 and m.autopilot == 8:  # MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID
                self.aligners.setdefault(sysid, RemoteAligner(sysid, compid))
            return
        ra = self.aligners.get(sysid)
        if ra is None or compid != ra.compid:
            return  # the autopilot's own messages: not ours to show
        ra.add(m)

    def statuses(self) -> list[Status]:
        return [self.aligners[k].status(self.url) for k in sorted(self.aligners)]

    async def run(self, on_update=None, until=None, duration_s=None):
        """Listen until ``until(monitor)`` is true, ``duration_s`` passes or cancelled."""
        from drivers.links import MavLink

        link = MavLink(self.url, source_system=255, source_component=190, key=self.key,
                       allow_unsigned=self.allow_unsigned and self.key is not None)
        await link.open()
        t_end = None if duration_s is None else time.monotonic() + duration_s
        next_ui = 0.0
        try:
            while True:
                try:
                    item = await link.get(timeout=0.1)
                except asyncio.TimeoutError:
                    item = ()
                if item is None:
                    break
                if item:
                    self.add(item[1])
                now = time.monotonic()
                if on_update is not None and now >= next_ui:
                    next_ui = now + 0.1
                    on_update(self)
                if until is not None and until(self):
                    break
                if t_end is not None and now >= t_end:
                    break
        finally:
            await link.close()
        if on_update is not None:
            on_update(self)  # the last state seen
        return self
