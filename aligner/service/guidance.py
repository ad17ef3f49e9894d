"""The guided turn: when one orientation leaves the heading or the level unresolved and a
turn would resolve it, tell the operator what to do and follow what happens.

In one orientation at rest the east gyro bias cannot be told from the heading, nor the
horizontal accelerometer biases from the tilt (method.md section 8): a gyrocompass
heading and the level then sit at sigmas set by the profile's priors, however long the
rest. A turn about the vertical and a second rest separate them. :class:`TurnGuide`
decides from the running estimate, not from the profile: once the fine alignment has run
the profile's ``min_fine_s`` at rest, an attitude angle that the data did not determine
(``observability.attitude`` false) with a sigma above its target is one a turn resolves:

- ``heading``: a gyrocompass heading (a compass or reference heading does not improve
  with a turn);
- ``level``: the larger of the roll and pitch sigmas.

States (``state`` of the result's ``guidance`` block, docs/result-schema.md):

``turn``
    the instruction :data:`TURN_ACTION` stands (from ``t_instructed_s``, vehicle time);
``turning``
    a motion started after the instruction (``t_turn_start_s``);
``resting``
    it ended (``t_turn_end_s``; ``turned_deg``, the turn as the gyros measured it): the
    new rest; waiting for the sigmas to fall;
``enough``
    every quantity the turn was to resolve is below its target (``t_enough_s``, the
    sigmas before and after);
``not_enough``
    the session ended after the turn with a sigma still above its target;
``advised``
    a final result in one orientation whose heading or level a turn would resolve: the
    advice for the next alignment (no turn came before the session ended, or it ended
    early, as a MEMS alignment whose level is at its floor does after ``min_fine_s``).

A rest after the turn of ``min_fine_s`` that leaves a sigma above its target (a push, too
small a turn) gives the instruction again, for what is still above. The guide does no I/O: the session
updates it at each convergence check, and the live service publishes its changes.
"""

from __future__ import annotations

import math
import re

from .. import units as u

#: what the operator is told to do
TURN_ACTION = "turn the vehicle about 90 deg and leave it still"
STATES = ("turn", "turning", "resting", "enough", "not_enough", "advised")


#: the start of each state's message (a monitor reads the state back from the STATUSTEXT)
_PREFIX = (("turn", TURN_ACTION), ("turning", "turning"), ("resting", "at rest after the"),
           ("enough", "the turn was enough"), ("not_enough", "the turn was not enough"), ("advised", "for a better "))


#: "heading sigma 13.7 -> 0.407 deg" in a message: a quantity, its sigma before (and after)
_PAIR = re.compile(r"\b(heading|level) sigma ([0-9.eE+-]+)(?: -> ([0-9.eE+-]+))? deg")
#: the turn's angle in the turning and resting messages
_TURNED = re.compile(r"^(?:turning \((-?\d+) deg so far\)|at rest after the (\d+) deg turn)")
#: what a published message carries beyond state, action and message (the rest of the
#: block, its vehicle times, instruction count and targets, is not published)
PUBLISHED = ("resolves", "turned_deg", "heading_sigma_before_deg", "heading_sigma_after_deg",
             "level_sigma_before_deg", "level_sigma_after_deg")


def _num(x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def from_message(text: str, prev: dict | None = None) -> dict | None:
    """A published guidance message (the STATUSTEXT after "ALN ") as the part of the
    guidance block it carries, or None when it is not one (``aligner monitor``).

    ``{state, action, message}`` and :data:`PUBLISHED`: ``resolves`` and the sigmas (deg,
    to the message's 3 significant digits) named in the text, ``turned_deg`` from the
    turning and resting messages. ``prev`` (the block from the messages before) gives what
    a message does not repeat, as the aligner's block keeps it from state to state: the
    sigmas and ``resolves`` through ``turning``, the angle after ``resting``; a new
    instruction starts afresh."""
    state = None
    for st, prefix in _PREFIX:
        if text.startswith(prefix) and (st != "turn" or not text.startswith("turning")):
            state = st
            break
    if state is None:
        return None
    g = {"state": state, "action": TURN_ACTION if state in ("turn", "advised") else None, "message": text}
    keep = prev if prev is not None and state != "turn" else {}
    pairs = _PAIR.findall(text)
    if pairs:
        g["resolves"] = [name for name, _, _ in pairs]
        for name, before, after in pairs:
            g[f"{name}_sigma_before_deg"] = _num(before)
            g[f"{name}_sigma_after_deg"] = _num(after) if after else None
    else:
        for k in PUBLISHED:
            if k in keep and k != "turned_deg":
                g[k] = keep[k]
    m = _TURNED.match(text)
    if m:
        g["turned_deg"] = _num(m.group(1) or m.group(2))
    elif "turned_deg" in keep and state != "advised":
        g["turned_deg"] = keep["turned_deg"]
    return g


def _r(x, nd=6):
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def sigma_deg(x) -> float | None:
    """A sigma in rad as degrees, None when it is not a finite number."""
    return float(u.deg(float(x))) if x is not None and math.isfinite(x) else None


def unresolved(est, conv) -> dict:
    """What a turn would resolve in ``est`` (the core's SI estimate): ``{"heading": sigma,
    "level": sigma}`` (deg) for each attitude quantity the data did not determine whose
    sigma is above its target (``conv``: the profile's Convergence)."""
    if est is None or est.C_b_n is None:
        return {}
    sig = [sigma_deg(x) for x in est.euler_sigma]
    seen = est.attitude_observable
    out = {}
    if (est.heading_source == "gyrocompass" and est.euler[2] is not None and sig[2] is not None
            and not seen[2] and sig[2] > conv.heading_sigma_deg):
        out["heading"] = sig[2]
    if sig[0] is not None and sig[1] is not None and not (seen[0] and seen[1]):
        lv = max(sig[0], sig[1])
        if lv > conv.level_sigma_deg:
            out["level"] = lv
    return out


def _sigmas(est) -> dict:
    """The heading and level sigmas (deg) of ``est``, those it has."""
    if est is None or est.C_b_n is None:
        return {}
    sig = [sigma_deg(x) for x in est.euler_sigma]
    out = {}
    if est.euler[2] is not None and sig[2] is not None:
        out["heading"] = sig[2]
    if sig[0] is not None and sig[1] is not None:
        out["level"] = max(sig[0], sig[1])
    return out


def _turned(events):
    """The turn's angle (deg): the largest excursion of the integrated gyros from the rest
    attitude before it, over its motion events (the gyros measure the turn itself; the
    estimated yaw also moves by the correction the new orientation brings)."""
    ex = [getattr(e, "max_excursion_deg", None) for e in events]
    ex = [float(x) for x in ex if x is not None and math.isfinite(x)]
    return round(max(ex), 1) if ex else None


class TurnGuide:
    """The guided turn's state for one session (module docstring).

    Parameters
    ----------
    conv : the sensor profile's :class:`~aligner.service.convergence.Convergence`
    """

    def __init__(self, conv):
        self.conv = conv
        self.state: str | None = None
        self.resolves: list = []  # "heading", "level"
        self.before: dict = {}  # quantity -> sigma (deg) when instructed
        self.after: dict = {}
        self.target: dict = {}
        self.t_instructed = self.t_turn_start = self.t_turn_end = self.t_enough = None
        self.turned_deg = None
        self.instructions = 0  # how many times the instruction was given

    def _targets(self, names):
        return {n: self.conv.heading_sigma_deg if n == "heading" else self.conv.level_sigma_deg for n in names}

    def _instruct(self, t, need):
        self.state = "turn"
        self.resolves = sorted(need)
        self.before = dict(need)
        self.target = self._targets(self.resolves)
        self.after = {}
        self.t_instructed, self.t_turn_start, self.t_turn_end, self.t_enough = t, None, None, None
        self.turned_deg = None
        self.instructions += 1

    def _met(self, est) -> bool:
        s = _sigmas(est)
        return all(n in s and s[n] <= self.target[n] for n in self.resolves)

    def update(self, t, fine_elapsed_s, est, events, moving) -> bool:
        """One convergence check: ``t`` vehicle time (s), ``fine_elapsed_s`` the fine
        alignment's time, ``est`` the running estimate (the core's, SI), ``events`` the rest detector's
        motion events, ``moving`` its verdict now. True when the state changed."""
        before = (self.state, self.instructions)
        if self.state is None:
            if fine_elapsed_s >= self.conv.min_fine_s and not moving:
                need = unresolved(est, self.conv)
                if need:
                    self._instruct(t, need)
        elif self.state == "turn":
            ev = [e for e in events if e.t_start is not None and e.t_start >= self.t_instructed - 1.0]
            if ev:
                self.state = "turning"
                self.t_turn_start = float(ev[0].t_start)
        if self.state == "turning":
            ev = [e for e in events if e.t_start is not None and e.t_start >= self.t_turn_start - 1e-9]
            self.turned_deg = _turned(ev)
            if ev and all(e.t_end is not None for e in ev) and not moving:
                self.state = "resting"
                self.t_turn_end = float(max(e.t_end for e in ev))  # (a turn in steps: the end of the last)
        if self.state == "resting":
            self.after = {n: v for n, v in _sigmas(est).items() if n in self.resolves}
            if self._met(est):
                self.state = "enough"
                self.t_enough = t
            elif t - self.t_turn_end >= self.conv.min_fine_s and not moving:
                still = {n: v for n, v in self.after.items() if v > self.target[n]}
                if still:  # too small a turn (or a push): another one
                    self._instruct(t, still)
        return (self.state, self.instructions) != before

    def finish(self, t, est) -> None:
        """The session's final estimate ``est``: judge a turn under way by it, or give the advice
        a final estimate calls for."""
        if self.state in ("turning", "resting"):
            self.after = {n: v for n, v in _sigmas(est).items() if n in self.resolves}
            if self._met(est):
                self.state, self.t_enough = "enough", t
            else:
                self.state = "not_enough"
        elif self.state == "turn":
            if not self._met(est):
                self.state = "advised"  # (no turn came after the instruction)
            elif self.instructions > 1:  # the rest after an earlier turn did it in the end
                self.after = {n: v for n, v in _sigmas(est).items() if n in self.resolves}
                self.state, self.t_enough = "enough", t
            else:
                self.state = None  # (met without a turn: nothing to advise)
        elif self.state is None:
            need = unresolved(est, self.conv)
            if need:
                self._instruct(t, need)  # (the sigmas of the end: the advice's "before")
                self.state = "advised"

    @property
    def instruction(self) -> str | None:
        return TURN_ACTION if self.state in ("turn", "advised") else None

    def message(self) -> str | None:
        """The state in one short sentence (STATUSTEXT, the plain lines)."""
        def pair(n):
            b, a = self.before.get(n), self.after.get(n)
            return f"{n} sigma {b:.3g}" + (f" -> {a:.3g} deg" if a is not None else " deg")

        what = ", ".join(pair(n) for n in self.resolves)
        if self.state == "turn":
            return f"{TURN_ACTION} ({what})"
        if self.state == "advised":
            return f"for a better {' and '.join(self.resolves)}: {TURN_ACTION}, then align again ({what})"
        if self.state == "turning":
            return "turning" + (f" ({self.turned_deg:.0f} deg so far)" if self.turned_deg is not None else "")
        if self.state == "resting":
            turned = f" {abs(self.turned_deg):.0f} deg" if self.turned_deg is not None else ""
            return f"at rest after the{turned} turn: keep it still ({what})"
        if self.state == "enough":
            return f"the turn was enough: {what}"
        if self.state == "not_enough":
            return f"the turn was not enough: {what}"
        return None

    def as_dict(self) -> dict | None:
        """The result's ``guidance`` block (docs/result-schema.md), or None."""
        if self.state is None:
            return None
        return {
            "state": self.state,
            "action": self.instruction,
            "resolves": list(self.resolves),
            "message": self.message(),
            "t_instructed_s": _r(self.t_instructed, 3),
            "t_turn_start_s": _r(self.t_turn_start, 3),
            "t_turn_end_s": _r(self.t_turn_end, 3),
            "turned_deg": self.turned_deg,
            "t_enough_s": _r(self.t_enough, 3),
            "instructions": self.instructions,
            "heading_sigma_before_deg": _r(self.before.get("heading")),
            "heading_sigma_after_deg": _r(self.after.get("heading")),
            "level_sigma_before_deg": _r(self.before.get("level")),
            "level_sigma_after_deg": _r(self.after.get("level")),
            "target_deg": {n: v for n, v in self.target.items()},
        }
