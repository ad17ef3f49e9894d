"""What ``aligner noise`` makes of a measurement: the document, the sensor profile, the plot, the tables.

The JSON document ``aligner.noise/1`` (:func:`noise_document`: every figure in datasheet
units with its interval, the Allan curves, the closest sensor profile), a sensor profile
TOML that ``--sensor FILE`` accepts (:func:`profile_toml`, the bias instability as the
profile's Gauss-Markov bias through :func:`gauss_markov_from_allan`), the log-log Allan plot
with the fitted lines (:func:`write_plot`, matplotlib) and the rich tables
(:func:`print_tables`). The measurement is :class:`aligner.noise.NoiseMeasurement`; the
command that makes it is :mod:`aligner.service.noise_cmd`.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import units as u
from ..errors import AlignerError, BadInputError, NoDataError

if TYPE_CHECKING:
    from .noise_input import NoiseInput

SCHEMA = "aligner.noise/1"
#: ADEV of the flicker floor per unit bias instability B (IEEE 952): sqrt(2 ln 2 / pi)
FLICKER_ADEV = math.sqrt(2.0 * math.log(2.0) / math.pi)
#: a first-order Gauss-Markov process of 1-sigma s and correlation time T has its largest
#: Allan deviation, GM_PEAK_ADEV * s, at tau = GM_PEAK_TAU * T (maximum of
#: 2 s^2 T / tau * (1 - T / (2 tau) * (3 - 4 exp(-tau/T) + exp(-2 tau/T))))
GM_PEAK_ADEV = 0.6173643
GM_PEAK_TAU = 1.8926177
# the sensor profile file's ranges (aligner.sensor.PROFILE_KEYS), file units
_ARW_RANGE, _VRW_RANGE, _TAU_RANGE = (1e-6, 1e3), (1e-4, 1e5), (1e-3, 1e9)


# ----------------------------------------------------------------------------------------
# the figures


def _vi(v, lo, hi, scale, nd=6) -> dict:
    def r(x):
        x = float(x) / scale
        return round(x, nd - 1 - int(math.floor(math.log10(abs(x))))) if x and math.isfinite(x) else (
            0.0 if x == 0 else None)

    return {"value": r(v), "interval": [r(lo), r(hi)]}


# (JSON key, TriadNoise attribute, datasheet unit) per sensor
_GYRO_FIGURES = (("arw_deg_rth", "white", u.ARW_DEG_RTH), ("bias_instability_dph", "bias_instability", u.DPH),
                 ("rrw_deg_h_rth", "rrw", u.RRW_DEG_H_RTH))
_ACCEL_FIGURES = (("vrw_ug_rthz", "white", u.VRW_UG_RTHZ), ("bias_instability_ug", "bias_instability", u.UG),
                  ("rrw_ug_rth", "rrw", u.ACCEL_RW_UG_RTH))


def _sig(x, nd=6) -> list:
    return [float(f"{v:.{nd}g}") if math.isfinite(v) else None for v in np.asarray(x, dtype=float)]


def _triad_doc(tri, figures, adev_scale) -> dict:
    out = {}
    for i, ax in enumerate("xyz"):
        d = {key: _vi(getattr(tri, attr)[i], getattr(tri, attr + "_lo")[i], getattr(tri, attr + "_hi")[i], scale)
             for key, attr, scale in figures}
        c = tri.curves[i]
        d["fit_chi2_dof"] = round(float(tri.fits[i].chi2_dof), 3)
        d["allan"] = {"tau_s": _sig(c.taus), "adev": _sig(c.adev / adev_scale), "lo": _sig(c.lo / adev_scale),
                      "hi": _sig(c.hi / adev_scale)}
        out[ax] = d
    return out


def gauss_markov_from_allan(B: float, N: float, K: float, taus) -> tuple[float, float, str]:
    """The first-order Gauss-Markov bias of the profile format from a measured bias instability.

    The process's Allan deviation peaks at ``GM_PEAK_ADEV * sigma`` at ``tau = GM_PEAK_TAU
    * T``; the peak is put on the flicker floor ``FLICKER_ADEV * B`` where the measured
    curve is lowest: ``tau_min = sqrt(3) N / K``, where the white and rate random walk
    lines cross, or the longest tau measured when there is no rate random walk (T is then
    a lower bound). So ``sigma = FLICKER_ADEV B / GM_PEAK_ADEV = 1.076 B`` and
    ``T = tau_min / GM_PEAK_TAU``.

    Parameters
    ----------
    B : bias instability (rad/s or m/s^2); N : white noise (rad/sqrt(s) or m/s/sqrt(s));
    K : rate random walk (rad/s/sqrt(s) or m/s^2/sqrt(s)); taus : (K,) s, the measured taus

    Returns
    -------
    ``(sigma, T_s, basis)``: the 1-sigma (unit of ``B``), the correlation time (s) and
    where ``tau_min`` came from (``"white/rrw crossing"``, ``"longest tau"``);
    ``(0, nan, "none")`` when ``B`` is 0
    """
    if not B > 0:
        return 0.0, float("nan"), "none"
    longest = float(np.max(taus))
    if K > 0 and N > 0:
        tau_min, basis = min(math.sqrt(3.0) * N / K, longest), "white/rrw crossing"
    else:
        tau_min, basis = longest, "longest tau"
    return FLICKER_ADEV * B / GM_PEAK_ADEV, tau_min / GM_PEAK_TAU, basis


def loadable_profiles():
    """Every sensor profile that loads, by name (a broken user's file is skipped, said)."""
    from ..configfiles import load_sensor_profile, sensor_profile_names

    out, bad = {}, []
    for name in sensor_profile_names():
        try:
            out[name] = load_sensor_profile(name)
        except AlignerError as exc:
            bad.append(f"sensor profile {name} not compared: {exc}")
    return out, bad


def noise_document(m, inp: NoiseInput, profiles: dict) -> dict:
    """The ``aligner.noise/1`` document.

    Parameters
    ----------
    m : :class:`aligner.noise.NoiseMeasurement`
    inp : the input it was measured on
    profiles : name -> :class:`aligner.sensor.SensorModel`, to find the closest

    Returns
    -------
    dict: ``schema``, ``input``, ``rest`` (``seconds`` used of ``of_seconds``, ``runs``),
    ``confidence``, ``gyro`` and ``accel`` with ``x``/``y``/``z`` each holding its figures
    as ``{"value", "interval": [lo, hi]}`` (gyro ``arw_deg_rth``, ``bias_instability_dph``,
    ``rrw_deg_h_rth``; accelerometer ``vrw_ug_rthz``, ``bias_instability_ug``,
    ``rrw_ug_rth``), ``fit_chi2_dof`` and the ``allan`` curve (``tau_s``; ``adev``,
    ``lo``, ``hi`` in deg/h or micro-g), ``closest_profile``, ``profile_distances``,
    ``warnings``.
    """
    from ..noise import closest_profile, profile_distance

    doc = {
        "schema": SCHEMA,
        "input": {"source": inp.source, "stream": inp.stream, "message": inp.message, "samples": int(inp.samples),
                  "rate_hz": round(inp.rate_hz, 3), "duration_s": round(inp.duration_s, 3)},
        "rest": {"seconds": round(m.seconds, 3), "of_seconds": round(inp.duration_s, 3), "samples": int(m.n_samples),
                 "runs": int(m.n_runs)},
        "confidence": m.confidence,
        "gyro": _triad_doc(m.gyro, _GYRO_FIGURES, u.DPH),
        "accel": _triad_doc(m.accel, _ACCEL_FIGURES, u.UG),
        "closest_profile": None,
        "profile_distances": {},
        "warnings": list(inp.notes),
    }
    if profiles:
        prof, dist = closest_profile(m, list(profiles.values()))
        doc["closest_profile"] = {"name": prof.name, "distance": round(dist, 4),
                                  "arw_deg_rth": prof.arw / u.ARW_DEG_RTH, "vrw_ug_rthz": prof.vrw / u.VRW_UG_RTHZ}
        doc["profile_distances"] = {n: round(profile_distance(m, p), 4) for n, p in profiles.items()}
    chi = [doc[s][ax]["fit_chi2_dof"] for s in ("gyro", "accel") for ax in "xyz"]
    if max(chi) > 5.0:
        doc["warnings"].append(f"the Allan curves are not all described by the noise terms (chi-square per dof up to "
                               f"{max(chi):.0f}): an on-board filter or a disturbance; the intervals are widened by it")
    return doc


# ----------------------------------------------------------------------------------------
# the profile


def _num(x: float) -> str:
    return f"{float(x):.6g}"


def _clamp(x, rng):
    return min(max(x, rng[0]), rng[1])


def _white_entry(tri, wscale: float, wrng, base_value: float, closest: str) -> tuple[float, str, bool]:
    """A profile's white noise from a triad's measurement: ``(value in the profile's unit,
    its comment, measured)``: the largest axis the data pin down, else ``base_value``."""
    from ..noise import pinned_down

    ok = pinned_down(tri.white, tri.white_lo, tri.white_hi)
    if ok.any() and np.max(tri.white[ok]) > 0:
        i = int(np.argmax(np.where(ok, tri.white, -1.0)))
        return (_clamp(float(tri.white[i]) / wscale, wrng),
                f"measured, axis {'xyz'[i]}: [{_num(tri.white_lo[i] / wscale)}, {_num(tri.white_hi[i] / wscale)}]", True)
    if np.nanmax(np.nan_to_num(tri.white)) > 0:
        j = int(np.argmax(np.nan_to_num(tri.white)))
        seen = (f"the measurement does not pin it down (largest, axis {'xyz'[j]}: {_num(tri.white[j] / wscale)} "
                f"[{_num(tri.white_lo[j] / wscale)}, {_num(tri.white_hi[j] / wscale)}])")
    else:
        seen = "the measurement found no white noise"
    return float(base_value), f"from '{closest}': {seen}", False


def profile_toml(m, doc: dict, name: str = "measured") -> str:
    """A sensor profile (the format of config/sensors/*.toml) from a measurement.

    White noise: the largest axis whose interval pins it down (:func:`aligner.noise.pinned_down`;
    a filter whose Q is below an axis's noise reports sigmas too small); where no axis is
    pinned down, the closest profile's value, and the file says so. Bias instability: the largest axis's, as the profile's first-order
    Gauss-Markov ``bias_instability_*`` and ``bias_tau_s`` (:func:`gauss_markov_from_allan`).
    Bias priors, the magnetometer, the rest detector and the convergence thresholds: the
    closest profile's, and the file says so.
    """
    from ..configfiles import find_config_file, load_toml

    closest = (doc.get("closest_profile") or {}).get("name")
    if closest is None:
        raise NoDataError("no sensor profile to take the bias priors from: the profile cannot be written")
    base = load_toml(find_config_file("sensors", closest, "sensor profile"))
    lines = [f"# Sensor profile measured by `aligner noise` from {doc['input']['source']}",
             f"# ({doc['rest']['seconds']:g} s of rest of {doc['rest']['of_seconds']:g} s, {doc['input']['rate_hz']:g} Hz,"
             f" {doc['input']['stream']}).",
             f"# Noise: measured, the largest axis the data pin down, else the closest profile's ({m.confidence * 100:g} %",
             "# intervals in the comments).",
             "# Bias priors (bias_sigma_*), [mag], [rest] and [converge]: taken from the closest profile,",
             f"# '{closest}' (distance {doc['closest_profile']['distance']:g}); the measurement says nothing about a",
             "# turn-on bias. Set them from the datasheet if it gives them.",
             f'name = "{name}"']
    sections = (("accel", m.accel, "vrw_ug_rthz", u.VRW_UG_RTHZ, _VRW_RANGE, "bias_sigma_ug", "bias_instability_ug",
                 u.UG, "micro-g"),
                ("gyro", m.gyro, "arw_deg_rth", u.ARW_DEG_RTH, _ARW_RANGE, "bias_sigma_dph", "bias_instability_dph",
                 u.DPH, "deg/h"))
    white = {sec: _white_entry(tri, wscale, wrng, base.get(sec, {})[wkey], closest)
             for sec, tri, wkey, wscale, wrng, *_ in sections}
    how = lambda sec: "measured" if white[sec][2] else f"from {closest}"  # noqa: E731
    lines += [f'description = "{_num(white["gyro"][0])} deg/sqrt(h) ARW ({how("gyro")}), '
              f'{_num(white["accel"][0])} micro-g/sqrt(Hz) VRW ({how("accel")})"', ""]
    for sec, tri, wkey, wscale, wrng, pkey, bkey, bscale, bunit in sections:
        btab = base.get(sec, {})
        lines.append(f"[{sec}]")
        lines.append(f"{pkey} = {_num(btab[pkey])}  # from '{closest}'")
        lines.append(f"{wkey} = {_num(white[sec][0])}  # {white[sec][1]}")
        rscale = u.RRW_DEG_H_RTH if sec == "gyro" else u.ACCEL_RW_UG_RTH
        runit = "deg/h/sqrt(h)" if sec == "gyro" else "micro-g/sqrt(h)"
        gms = [gauss_markov_from_allan(float(tri.bias_instability[j]), float(tri.white[j]), float(tri.rrw[j]),
                                       tri.curves[j].taus) for j in range(3)]
        j = int(np.argmax([g[0] for g in gms]))
        s, T, basis = gms[j]
        if s > 0 and math.isfinite(s):
            lines.append(f"# bias instability B = {_num(tri.bias_instability[j] / bscale)} {bunit} (axis {'xyz'[j]}, "
                         f"the largest; [{_num(tri.bias_instability_lo[j] / bscale)}, "
                         f"{_num(tri.bias_instability_hi[j] / bscale)}]) as a first-order Gauss-Markov bias:")
            lines.append(f"# sigma = {FLICKER_ADEV:.4f} B / {GM_PEAK_ADEV:.4f}, T = tau_min / {GM_PEAK_TAU:.4f}, "
                         f"tau_min from the {basis} (docs/noise.md)")
            lines.append(f"{bkey} = {_num(min(s / bscale, 1e6))}")
            lines.append(f"bias_tau_s = {_num(_clamp(T, _TAU_RANGE))}")
        else:
            lines.append("# no bias instability above the white noise: the bias is modelled as a constant")
        k = int(np.argmax(np.nan_to_num(tri.rrw)))
        if tri.rrw[k] > 0:
            lines.append(f"# rate random walk {_num(tri.rrw[k] / rscale)} {runit} (axis {'xyz'[k]}, "
                         f"[{_num(tri.rrw_lo[k] / rscale)}, {_num(tri.rrw_hi[k] / rscale)}]): the profile has no term "
                         "of its own for it")
        lines.append("")
    for sec in ("mag", "rest", "converge"):
        if isinstance(base.get(sec), dict):
            lines.append(f"[{sec}]  # from '{closest}'")
            lines += [f"{k} = {_num(v)}" for k, v in base[sec].items()]
            lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------
# plot and table


def write_plot(m, path) -> bool:
    """The log-log Allan deviation of each axis with its interval and the fitted lines.
    False (and one sentence on stderr) when matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("aligner: --plot needs matplotlib (pip install 'aligner[report]'): no plot written", file=sys.stderr)
        return False
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for ax_plot, tri, scale, unit, title in ((axes[0], m.gyro, u.DPH, "deg/h", "gyro"),
                                             (axes[1], m.accel, u.UG, "micro-g", "accelerometer")):
        for i, (c, f, col) in enumerate(zip(tri.curves, tri.fits, ("C0", "C1", "C2"))):
            y = c.adev / scale
            ax_plot.errorbar(c.taus, y, yerr=[y - c.lo / scale, c.hi / scale - y], fmt="o", ms=3, color=col,
                             label=f"{'xyz'[i]}", capsize=2)
            tt = np.geomspace(c.taus[0], c.taus[-1], 200)
            ax_plot.plot(tt, np.sqrt(f.model(tt)) / scale, "-", color=col, lw=1)
            for term, ls in (("white", "--"), ("flicker", ":"), ("rrw", "-.")):
                v = f.term(term, tt)
                if np.any(v > 0):
                    ax_plot.plot(tt, np.sqrt(v) / scale, ls, color=col, lw=0.8, alpha=0.7)
        lo = min(float(np.min(c.lo[c.lo > 0])) for c in tri.curves if np.any(c.lo > 0)) / scale
        hi = max(float(np.max(c.hi)) for c in tri.curves) / scale
        ax_plot.set_ylim(lo / 3.0, hi * 3.0)  # the fitted lines beyond the data's range say nothing
        ax_plot.set_xscale("log")
        ax_plot.set_yscale("log")
        ax_plot.set_xlabel("tau (s)")
        ax_plot.set_ylabel(f"Allan deviation ({unit})")
        ax_plot.set_title(f"{title}: points {m.confidence * 100:g} %, fit -, white --, bias instability :, "
                          "rate random walk -.", fontsize=8)
        ax_plot.grid(True, which="both", alpha=0.3)
        ax_plot.legend()
    fig.tight_layout()
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
    except OSError as exc:
        raise BadInputError(f"cannot write the plot {path}: {exc.strerror}") from None
    finally:
        plt.close(fig)
    return True


def _cell(f: dict, nd=3) -> str:
    v, (lo, hi) = f["value"], f["interval"]
    if v is None:
        return "-"
    g = lambda x: "?" if x is None else f"{x:.{nd}g}"  # noqa: E731
    return f"{g(v)} [{g(lo)}, {g(hi)}]"


def print_tables(doc: dict, console=None) -> None:
    """The figures of :func:`noise_document` as rich tables."""
    from rich.table import Table

    from .cli_output import console as stdout_console

    con = console or stdout_console()  # (no wrapping into a file or a pipe: a note stays one line)
    i, r = doc["input"], doc["rest"]
    con.print(f"[bold]{i['source']}[/]: {i['stream']}, {i['rate_hz']:g} Hz; rest used [cyan]{r['seconds']:.1f} s of "
              f"{r['of_seconds']:.1f} s[/] ({r['samples']} samples, {r['runs']} run{'s' if r['runs'] != 1 else ''})")
    pc = f"{doc['confidence'] * 100:g} %"
    for sensor, cols in (("gyro", (("arw_deg_rth", "ARW deg/√h"), ("bias_instability_dph", "bias instability deg/h"),
                                   ("rrw_deg_h_rth", "rate random walk deg/h/√h"))),
                         ("accel", (("vrw_ug_rthz", "VRW µg/√Hz"), ("bias_instability_ug", "bias instability µg"),
                                    ("rrw_ug_rth", "random walk µg/√h")))):
        t = Table(title=f"{'gyros' if sensor == 'gyro' else 'accelerometers'} (value [{pc} interval])",
                  title_justify="left")
        t.add_column("axis")
        for _, label in cols:
            t.add_column(label, justify="right")
        t.add_column("fit χ²/dof", justify="right")
        for ax in "xyz":
            d = doc[sensor][ax]
            t.add_row(ax, *[_cell(d[k]) for k, _ in cols], f"{d['fit_chi2_dof']:.2g}")
        con.print(t)
    cp = doc.get("closest_profile")
    if cp:
        con.print(f"closest profile: [green]{cp['name']}[/] (ARW {cp['arw_deg_rth']:g} deg/√h, VRW "
                  f"{cp['vrw_ug_rthz']:g} µg/√Hz; distance {cp['distance']:.2f}, the rms natural-log ratio of the white "
                  "noise)")
    for w in doc["warnings"]:
        con.print(f"[yellow]note:[/] {w}")
