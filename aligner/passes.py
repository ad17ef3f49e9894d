"""The state of one pass of the fine filter over the stored intervals (:class:`Pass`) and
what its steps use that does not change between calls (:class:`RunConstants`). The
steps of :mod:`aligner.conventional` and :mod:`aligner.proposed` read and write a pass
by attribute; :class:`aligner.fine.Aligner` makes them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .strapdown import NavState
from .swayfree import SwayMeans

@dataclass(frozen=True)
class RunConstants:
    """What a pass's filter steps use and that does not change between calls
    (:meth:`aligner.fine.Aligner._run_constants`): noise densities, measurement matrices and noises."""

    Qc: np.ndarray  # (12, 12) continuous noise densities [n_a, n_g, w_ba, w_bg] (errormodel.G_matrix's order)
    tau_a: float | None  # s, accelerometer-bias correlation time (None: random constants)
    tau_g: float | None  # s, gyro-bias correlation time
    R_pos: np.ndarray  # (3, 3) known-position noise, [l, L, h]
    R_v: np.ndarray  # (3, 3) zero-velocity noise
    n: int  # states: 15, or 18 with the reference attitude's own error
    H_v: np.ndarray  # (3, n) zero velocity
    H_r: np.ndarray  # (3, n) known position
    H_e: np.ndarray  # (3, n) reference attitude
    R_e: np.ndarray  # (3, 3) its numerical floor (the reference's error is a state)
    R_ref6: np.ndarray | None  # (3, 3) the reference's noise for the 6-state filter (no state for it)
    C_ref: np.ndarray | None  # reference attitude, body to NED
    w_ie: np.ndarray  # (3,) Earth rate in n
    g_n: np.ndarray  # (3,) gravity in n, [0, 0, g]
    site_r: np.ndarray  # (3,) the site, [l, L, h]
    zeros_n: np.ndarray  # (n,) the closed-loop prior state (kalman.correct does not write into it)
    mstack: dict  # measurement set -> stacked (H, R, ...): filled as the sets occur (mutable by design)


@dataclass
class Pass:
    """State of one pass of the fine filter over the stored intervals."""

    nav: NavState
    b_a: np.ndarray
    b_g: np.ndarray
    P: np.ndarray  # 15x15 covariance (both methods: the filter's, or the audit track)
    P6: np.ndarray | None = None  # proposed: the 6-state filter covariance
    # proposed: running sums of eq. 24
    sum_f: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sum_w: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sum_T: float = 0.0
    sum_Tthin: float = 0.0  # sum of T times the interval's noise thinning (Aligner._thinning)
    A: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # sum T_j C_j^T over rest intervals
    T_ref: float = 0.0  # rest time spent while the reference attitude held
    ref_valid: bool = True
    C_lin: np.ndarray | None = None  # linearization attitude: first estimate of the rest segment
    C_ref: np.ndarray | None = None  # reference attitude, corrected by its estimated error
    fixed_U: tuple | None = None  # proposed, second pass: bias means over all the rest data
    ls_solution: tuple | None = None  # proposed, second pass: eq. 23's joint solve, (end attitude, (9, 9) covariance [eps, b_a, b_g])
    t_preloaded: float = -np.inf  # proposed: the coarse window is already in the sums up to here
    sway: SwayMeans | None = None  # proposed on a swaying base: eq. 23-24 with the motion removed (first rest)
    # on a swaying base, before any motion: sum T C over the rest intervals of the attitude,
    # each correction applied to it as to the attitude (so it is the trajectory that ends at
    # the current estimate, carried by the gyros), and its time (mean_rest_attitude)
    rest_att: np.ndarray | None = None
    rest_att_T: float = 0.0
    x: np.ndarray | None = None  # iterated pass: the whole error state, open loop (no feedback)
    C_traj: np.ndarray | None = None  # iterated pass: linearize along the previous pass's trajectory
    was_moving: bool = False
    segments: int = 0  # rest segments begun after a motion
    k: int = 0  # next interval index
    nis_sum: float = 0.0
    nis_n: int = 0
    nis_aid: dict = field(default_factory=dict)  # aid -> kalman.add_nis_parts' record: which update was inconsistent
    rejected: int = 0
    mag_skipped: int = 0  # compass updates skipped for a disturbed field
    moved: bool = False  # a motion has been carried through in this pass
    last_mag_t: float = -np.inf
    cache_key: tuple | None = None
    cache_val: tuple | None = None
    cache6: tuple | None = None  # proposed: (key, Phi, Qd of the joint 21-state step, the 15-state cache it was made with)

    def mean_rest_attitude(self) -> np.ndarray | None:
        """The time-mean attitude of the rest before any motion on a swaying base (None
        elsewhere): the sway's mean, where the data trade the tilt against the
        accelerometer biases (its start and end lie up to the sway's amplitude from it)."""
        if self.rest_att is None or not self.rest_att_T > 0:
            return None
        U, _, Vt = np.linalg.svd(self.rest_att / self.rest_att_T)
        return U @ Vt
