"""What the bench measures against and how much of it a run does: the schema, the
targets, the states of the accuracy tables, and each section's size in a plan (``quick``
or ``full``)."""

from __future__ import annotations

import os
from dataclasses import dataclass

SCHEMA = "aligner.bench/1"
METHODS = ("proposed", "conventional")
TARGETS = {
    "core_proposed_samples_per_s": 1_000_000,
    "core_conventional_samples_per_s": 500_000,
    "replay_over_decode": 0.80,
    "live_latency_ms_p99": 2.0,
    "live_cpu_percent": 5.0,
    "vehicles": 10,
    "vehicles_rate_hz": 400.0,
    "memory_growth_mb": 5.0,
    "rms_over_limit": 1.2,
}
STATES = ("eps_n", "eps_e", "eps_d", "accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z")


@dataclass(frozen=True)
class Plan:
    """How much of each section to run (``quick`` or ``full``)."""

    name: str
    core_s: float  # s of 1-kHz data for the core
    core_repeats: int
    replay_s: float  # s of 1-kHz tlog
    replay_coarse_s: float
    live_s: float  # s of 1-kHz streaming
    live_coarse_s: float
    live_variant_s: float  # s of the 2-ms-estimator variant (0: not run)
    vehicles: int
    vehicles_rate_hz: float
    vehicles_s: float
    memory_emulated_s: float
    memory_speed: float
    memory_start_s: float  # vehicle s after which the "start" RSS is read (warm-up done)
    scenarios: tuple | None  # None: all of config/scenarios
    seeds: int
    accuracy_duration_s: float | None  # None: the scenario's
    paper: bool
    workers: int
    soak_emulated_s: float = 3600.0  # vehicle s of the soak (daemon, turns every soak_period_s, faults on)
    soak_speed: float = 50.0
    soak_period_s: float = 300.0
    soak_fine_s: float = 90.0  # fine alignment per rest (the daemon's --fine-s)
    soak_pause_after_s: float = 40.0  # the 3-s pause, this far into the second rest
    profile: bool = False  # profile the core (cProfile) and keep its top functions
    live_warmup_s: float = 1.0  # s at the start of each live run left out of the latencies
    live_floor_s: float = 10.0  # s of the bare reader at 1 kHz (bench_live_floor)
    noise_s: float = 3600.0  # s of the 1-kHz static log that aligner noise reads


def plan_for(quick: bool, seeds: int | None = None) -> Plan:
    if quick:
        # a smoke run: every section once, each as short as still exercises it (two rests
        # of the soak with 30-s fine alignments, 90 vehicle s of memory)
        return Plan("quick", core_s=45.0, core_repeats=1, replay_s=5.0, replay_coarse_s=2.0, live_s=0.8,
                    live_coarse_s=0.5, live_variant_s=0.0, vehicles=2, vehicles_rate_hz=100.0, vehicles_s=0.8, memory_emulated_s=90.0,
                    memory_speed=60.0, memory_start_s=30.0, scenarios=("self-tactical",), seeds=seeds or 2,
                    accuracy_duration_s=60.0, paper=False, workers=1, soak_emulated_s=200.0, soak_speed=60.0,
                    soak_period_s=100.0, soak_fine_s=30.0, soak_pause_after_s=10.0,
                    live_warmup_s=0.3, live_floor_s=0.3, noise_s=30.0)
    return Plan("full", core_s=300.0, core_repeats=3, replay_s=120.0, replay_coarse_s=30.0, live_s=30.0,
                live_coarse_s=5.0, live_variant_s=10.0, vehicles=10, vehicles_rate_hz=400.0, vehicles_s=30.0, memory_emulated_s=3600.0,
                memory_speed=50.0, memory_start_s=120.0, scenarios=None, seeds=seeds or 50,
                accuracy_duration_s=None, paper=True, workers=max(1, os.cpu_count() or 1),
                profile=True)
