"""Where and how a deployment run lost control, from its trace (``s2s deploy`` prints it, stores it in
``diagnostics.json`` and draws ``loss.png``).

A run that ended in ``off_road``, ``spin``, ``stalled`` or ``timeout`` is described at two moments:

    loss    the last step: where the run ended
    onset   the first step of the final unstable stretch: the last time, before the loss, that the car was
            *settled* — body sideslip, heading error and lateral offset all small — is the step before it.
            That is where the trouble began, usually several metres before the car left the road. For a
            ``stalled`` run: the step after it last drove at half its reference speed.

At each moment: arc length, the corner it is in or approaching, speed and reference speed, the grip under
the car (μ), and the commands. Over the ``window_s`` before the loss: how hard and how often the steering
moved (its mean |Δδ| and the number of sign changes of δ), and whether the car was on a low-grip patch.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from s2s.core.track.ice import IceSite
from s2s.core.track.track import Track
from s2s.core.transfer.lap import LapResult

SETTLED_SIDESLIP_RAD = math.radians(4.0)  # |atan2(vy, vx)| below this …
SETTLED_HEADING_RAD = 0.1  # … and heading error to the waypoint below this …
SETTLED_OFFSET_M = 1.5  # … and within this of the centre-line: the car is under control
STALL_ONSET_SHARE = 0.5  # a stalled run's trouble began when it last drove at half its reference speed
WINDOW_S = 4.0  # how much of the run before the loss the steering summary and the figure cover


@dataclass(frozen=True)
class Moment:
    """The car at one step of a run (SI units; ``mu`` is the mean peak friction under the wheels)."""

    step: int
    t: float
    s_m: float
    lap_pct: float
    d_m: float
    speed_mps: float
    ref_speed_mps: float
    mu: float
    sideslip_rad: float
    tau: float
    delta: float
    corner: str  # "T3" (in it), "before T3" (within 100 m of its start), or "straight"
    ice: str  # "ice 2" when on or in the zones of patch 2, else ""


@dataclass(frozen=True)
class Loss:
    run: int
    outcome: str
    onset: Moment
    loss: Moment
    steer_d1: float  # mean |Δδ| over the window before the loss
    steer_reversals: int  # sign changes of δ (|δ| > 0.05) over the window
    on_low_grip: bool  # μ < 0.9 at some step of the window

    def line(self) -> str:
        """One line a user reads: where control was lost, at what speed and grip, and what the steering did."""
        o, e = self.onset, self.loss
        where = o.corner + (f", {o.ice}" if o.ice else "")
        return (f"run {self.run}: {self.outcome} at {e.lap_pct:.1f}% (s = {e.s_m:.0f} m); trouble from "
                f"s = {o.s_m:.0f} m ({where}) at {o.speed_mps:.1f} m/s (reference {o.ref_speed_mps:.1f}), "
                f"μ {o.mu:.2f}, δ {o.delta:+.2f}; last {WINDOW_S:g} s: Steer D1 {self.steer_d1:.3f}, "
                f"{self.steer_reversals} steering reversals")

    def to_dict(self) -> dict:
        return asdict(self)


def diagnose(results: list[LapResult], starts_m: list[float], lap_lengths_m: list[float], track: Track,
             sites: list[IceSite], zone_m: float) -> list[Loss]:
    """One :class:`Loss` per run that did not complete the lap, in run order; ``starts_m`` is where each run
    started and ``lap_lengths_m`` what it had to drive (m), ``zone_m`` the length of each patch's entry and
    exit zones."""
    return [_loss(run, result, track, sites, zone_m, start, length)
            for run, (result, start, length) in enumerate(zip(results, starts_m, lap_lengths_m))
            if result.outcome != "lap" and result.trace.get("t")]


def _loss(run: int, result: LapResult, track: Track, sites: list[IceSite], zone_m: float, start_s: float,
          lap_length_m: float) -> Loss:
    tr = {k: np.asarray(v, dtype=np.float64) for k, v in result.trace.items()}
    sideslip = np.arctan2(tr["vy"], np.maximum(np.abs(tr["vx"]), 0.5))
    settled = (np.abs(sideslip) < SETTLED_SIDESLIP_RAD) & (tr["he_rad"] < SETTLED_HEADING_RAD) & \
        (np.abs(tr["d_m"]) < SETTLED_OFFSET_M)
    last = len(tr["t"]) - 1
    if result.outcome == "stalled":  # a stopped car is "settled": its trouble began where it slowed
        settled = tr["speed"] >= STALL_ONSET_SHARE * tr["ref_speed"]
    calm = np.flatnonzero(settled[:last])
    onset = int(calm[-1]) + 1 if len(calm) else 0
    window = tr["t"] >= tr["t"][last] - WINDOW_S
    delta = tr["delta"][window]
    signs = np.sign(delta[np.abs(delta) > 0.05])
    d1 = np.abs(np.diff(delta))

    def moment(i: int) -> Moment:
        s = float(tr["s_m"][i])
        return Moment(i, float(tr["t"][i]), s, 100.0 * (s - start_s) / lap_length_m, float(tr["d_m"][i]),
                      float(tr["speed"][i]), float(tr["ref_speed"][i]), float(tr["mu"][i]), float(sideslip[i]),
                      float(tr["tau"][i]), float(tr["delta"][i]), corner_at(track, s), _ice_at(track, sites, s, zone_m))

    return Loss(run, result.outcome, moment(onset), moment(last), float(d1.mean()) if len(d1) else 0.0,
                int(np.count_nonzero(np.diff(signs))), bool((tr["mu"][window] < 0.9).any()))


def corner_at(track: Track, s: float, approach_m: float = 100.0) -> str:
    """The corner (numbered in driving order, as in ``paths.png``) that arc length ``s`` is in or approaching;
    on a closed track a corner may run across the start line."""
    local = float(track.wrap(s))
    turns = track.turns()

    def ahead(a: float, b: float) -> float:  # distance from a forward to b along the track (m)
        return (b - a) % track.length if track.closed else b - a

    for k, turn in enumerate(turns, start=1):
        if 0 <= ahead(turn.start_m, local) <= ahead(turn.start_m, turn.end_m):
            return f"T{k}"
    for k, turn in enumerate(turns, start=1):
        if 0 < ahead(local, turn.start_m) <= approach_m:
            return f"before T{k}"
    return "straight"


def _ice_at(track: Track, sites: list[IceSite], s: float, zone_m: float) -> str:
    """``ice k`` when ``s`` is on patch k or in its zones (a closed track's patch may cross the line)."""
    local = float(track.wrap(s))
    for site in sites:
        first, last = site.s0 - zone_m, site.s1 + zone_m
        offset = (local - first) % track.length if track.closed else local - first
        if 0 <= offset <= last - first:
            return f"ice {site.index + 1}"
    return ""


def plot_losses(results: list[LapResult], losses: list[Loss], title: str, out: Path) -> None:
    """PNG: for each run that lost control, the last ``WINDOW_S`` × 2 seconds against arc length — speed and
    reference speed, steering command, grip under the car, body sideslip — with the onset and the loss marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 8.5))
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True)
    for loss in losses:
        tr = {k: np.asarray(v, dtype=np.float64) for k, v in results[loss.run].trace.items()}
        keep = tr["t"] >= tr["t"][-1] - 2 * WINDOW_S
        s, colour = tr["s_m"][keep], f"C{loss.run % 10}"
        axes[0].plot(s, tr["speed"][keep], color=colour, label=f"run {loss.run}: {loss.outcome}")
        axes[0].plot(s, tr["ref_speed"][keep], color=colour, ls=":", lw=0.8)
        axes[1].plot(s, tr["delta"][keep], color=colour)
        axes[2].plot(s, tr["mu"][keep], color=colour)
        axes[3].plot(s, np.degrees(np.arctan2(tr["vy"], np.maximum(np.abs(tr["vx"]), 0.5)))[keep], color=colour)
        for ax in axes:
            ax.axvline(loss.onset.s_m, color=colour, ls="--", lw=0.8)
            ax.axvline(loss.loss.s_m, color=colour, lw=0.8)
    for ax, label in zip(axes, ("speed (m/s)\n(dotted: reference)", "steering δ (1)", "μ under the car",
                                "sideslip (deg)")):
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("s along the lap (m); dashed: onset, solid: loss of control")
    axes[0].set_title(title if losses else f"{title}: no run lost control", fontsize=10)
    if losses:
        axes[0].legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
