"""What a by-wire launch shows on the console: the safety gate's state changes with their
reason, a status line, and a summary at the end; for the stand-in tractor its tracking.

ROS-free: :class:`GateReport` is fed the key/value pairs of ``controller_node``'s
``/diagnostics`` status (:meth:`core.safety.GateStatus.as_key_values`) and the commands of
``controller/command_stamped``; :class:`TrackingReport` the simulator's true motion (``odom``)
and the ideal tractor of the true inputs (``ground_truth/reference``), paired by their stamp,
and the error the controller measured (``controller/tracking_error``). The launcher's monitor
node (:mod:`.by_wire_monitor`) only subscribes and hands the values over.

Every time here is the gate's own: the controller's steady clock (``t_s`` of its status and
the stamp of each command), so durations are those the gate decided on.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from ..core.safety import CHANNELS, REASONS, required_channels

ENGAGED = 'ENGAGED'
FAULT = 'FAULT'
SHORT = {
    'tractor_twist': 'twist',
    'implement_twist': 'impl',
    'hitch_angle': 'hitch',
    'road_wheel_angle': 'wheel',
    'reference': 'ref',
    'estimate': 'est',
    'tractor_accel': 'accel',
}
"""Short names of the gate's input channels for the status line."""
TRACTOR_INPUTS = ('tractor_twist', 'implement_twist', 'hitch_angle', 'road_wheel_angle')
"""The channels a tractor's bus feeds (the reference and estimate come from our nodes)."""
RAD_TO_DEG = 180.0 / math.pi
MAX_LISTED_FAULTS = 10


def _int(text: str | None) -> int:
    try:
        return int(text or 0)
    except ValueError:
        return 0


def _float(text: str | None) -> float:
    try:
        return float(text) if text not in (None, '', 'never') else math.nan
    except ValueError:
        return math.nan


@dataclass(frozen=True)
class GateSnapshot:
    """One status of the gate, parsed from its diagnostic key/values.

    ``ages_s`` holds NaN for an input never received; ``rejected`` every channel and reason
    (0 where the status carries none). Unknown keys are ignored, missing ones read as empty.
    """

    t_s: float
    state: str
    level: str
    message: str
    stale_channels: tuple[str, ...]
    ticks_engaged: int
    law_faults: int
    clock_faults: int
    ages_s: Mapping[str, float]
    accepted: Mapping[str, int]
    rejected: Mapping[str, Mapping[str, int]]

    @classmethod
    def from_key_values(cls, pairs: Iterable[tuple[str, str]]) -> 'GateSnapshot':
        kv = dict(pairs)
        stale = tuple(s.strip() for s in kv.get('stale_channels', '').split(',') if s.strip())
        return cls(
            t_s=_float(kv.get('t_s')),
            state=kv.get('state', ''),
            level=kv.get('level', ''),
            message=kv.get('message', ''),
            stale_channels=stale,
            ticks_engaged=_int(kv.get('ticks_engaged')),
            law_faults=_int(kv.get('law_faults')),
            clock_faults=_int(kv.get('clock_faults')),
            ages_s={ch: _float(kv.get(f'{ch}.age_s')) for ch in CHANNELS},
            accepted={ch: _int(kv.get(f'{ch}.accepted')) for ch in CHANNELS},
            rejected={
                ch: {r: _int(kv.get(f'{ch}.rejected.{r}')) for r in REASONS} for ch in CHANNELS
            },
        )


@dataclass
class _Fault:
    t_s: float
    message: str
    startup: bool
    """Before the gate had ever left FAULT (its inputs had not all arrived yet)."""


@dataclass
class GateReport:
    """The gate's story over one run: changes, the latest status and commands, the summary.

    Parameters
    ----------
    channels
        The inputs the gate requires (``core.safety.required_channels`` of the mode): the
        status line and the summary show these.
    """

    channels: tuple[str, ...] = required_channels('none')
    last: GateSnapshot | None = None
    t_first_s: float = math.nan
    engaged_s: float = 0.0
    t_engaged_since: float | None = None
    faults: list[_Fault] = field(default_factory=list)
    commands: int = 0
    t_command_s: float = math.nan
    afs_rad: float = math.nan
    yaw_moment_nm: float = math.nan
    peak_afs_rad: float = 0.0
    peak_yaw_moment_nm: float = 0.0
    _key: tuple[str, tuple[str, ...], str] | None = None
    _left_fault: bool = False

    def on_status(self, snap: GateSnapshot) -> str | None:
        """Take one status; the line to print if the gate changed (state, stale inputs or,
        for a stop, the message), else None."""
        if math.isnan(self.t_first_s):
            self.t_first_s = snap.t_s
        if snap.state == ENGAGED and self.t_engaged_since is None:
            self.t_engaged_since = snap.t_s
        elif snap.state != ENGAGED and self.t_engaged_since is not None:
            self.engaged_s += max(0.0, snap.t_s - self.t_engaged_since)
            self.t_engaged_since = None
        stopping = 'stopping' if snap.message.startswith('stopping') else ''
        key = (snap.state, snap.stale_channels, stopping)
        self.last = snap
        if key == self._key:
            return None
        entered_fault = snap.state == FAULT and (self._key is None or self._key[0] != FAULT)
        self._key = key
        if snap.state != FAULT:
            self._left_fault = True
        if entered_fault:
            self.faults.append(_Fault(snap.t_s, snap.message, not self._left_fault))
        return f'gate {snap.state} at {self.clock(snap.t_s)}: {snap.message}'

    def on_command(self, t_s: float, afs_rad: float, yaw_moment_nm: float) -> None:
        """One command as issued (the stamped mirror): its gate time and both values."""
        self.commands += 1
        self.t_command_s, self.afs_rad, self.yaw_moment_nm = t_s, afs_rad, yaw_moment_nm
        if math.isfinite(afs_rad):
            self.peak_afs_rad = max(self.peak_afs_rad, abs(afs_rad))
        if math.isfinite(yaw_moment_nm):
            self.peak_yaw_moment_nm = max(self.peak_yaw_moment_nm, abs(yaw_moment_nm))

    def clock(self, t_s: float) -> str:
        """``+12.34 s``: a gate time relative to the gate's first status."""
        if math.isnan(self.t_first_s) or not math.isfinite(t_s):
            return '+?'
        return f'+{t_s - self.t_first_s:.2f} s'

    @property
    def t_last_s(self) -> float:
        """The gate's latest time seen: its last status or its last command."""
        times = [
            t
            for t in (self.last.t_s if self.last else math.nan, self.t_command_s)
            if math.isfinite(t)
        ]
        return max(times) if times else math.nan

    def time_engaged_s(self) -> float:
        """Seconds in ENGAGED, up to the latest time seen if still engaged."""
        extra = 0.0
        if self.t_engaged_since is not None and math.isfinite(self.t_last_s):
            extra = max(0.0, self.t_last_s - self.t_engaged_since)
        return self.engaged_s + extra

    def no_input_yet(self) -> bool:
        """A status arrived and none of the tractor's inputs was ever received."""
        snap = self.last
        return snap is not None and all(
            not math.isfinite(snap.ages_s.get(ch, math.nan))
            and sum(snap.rejected.get(ch, {}).values()) == 0
            for ch in self.channels
            if ch in TRACTOR_INPUTS
        )

    def status_line(self) -> str:
        """``gate STATE | input ages (ms) ... | commands ...``: the latest of everything."""
        snap = self.last
        if snap is None:
            return 'gate: no status from controller_node yet'
        ages = ', '.join(
            f'{SHORT.get(ch, ch)} {_age_ms(snap.ages_s.get(ch, math.nan))}' for ch in self.channels
        )
        if self.commands:
            cmd = f'AFS {self.afs_rad * RAD_TO_DEG:+.3f} deg, RTV {self.yaw_moment_nm:+.0f} N m'
        else:
            cmd = 'no command received yet'
        return (
            f'gate {snap.state} {self.clock(self.t_last_s)} | input ages ms: {ages} | '
            f'{cmd} | engaged {self.time_engaged_s():.1f} s'
        )

    def summary(self) -> list[str]:
        """The run's gate summary: time engaged, faults, rejected samples per input."""
        snap = self.last
        if snap is None:
            return [
                'safety gate: no status received from controller_node (did it start? see its log)'
            ]
        span = self.t_last_s - self.t_first_s
        share = f' ({100.0 * self.time_engaged_s() / span:.0f} %)' if span > 0 else ''
        lines = [
            f'safety gate over {span:.2f} s of operation (from the first command): '
            f'engaged {self.time_engaged_s():.2f} s{share}, {snap.ticks_engaged} '
            f'commands engaged; last state {snap.state}'
        ]
        startup = sum(f.startup for f in self.faults)
        lines.append(
            f'  faults: {len(self.faults)}'
            + (f' ({startup} at start-up, before every input had arrived)' if startup else '')
            + (': each entry into FAULT with its reason' if self.faults else '')
        )
        for f in self.faults[:MAX_LISTED_FAULTS]:
            lines.append(
                f'    {self.clock(f.t_s)}{" (start-up)" if f.startup else ""}: {f.message}'
            )
        if len(self.faults) > MAX_LISTED_FAULTS:
            lines.append(f'    ... and {len(self.faults) - MAX_LISTED_FAULTS} more')
        lines.append(
            f'  law faults (non-finite request) {snap.law_faults}, clock faults {snap.clock_faults}'
        )
        lines.append('  input samples accepted / rejected:')
        for ch in self.channels:
            bad = snap.rejected.get(ch, {})
            n_bad = sum(bad.values())
            why = ', '.join(f'{r} {n}' for r, n in bad.items() if n)
            lines.append(
                f'    {ch:<17} {snap.accepted.get(ch, 0):8d} / {n_bad:<6d}'
                + (f' ({why})' if why else '')
            )
        if self.commands:
            lines.append(
                f'  commands: {self.commands} received, peak |AFS| '
                f'{self.peak_afs_rad * RAD_TO_DEG:.3f} deg, peak |RTV| '
                f'{self.peak_yaw_moment_nm:.0f} N m; last AFS '
                f'{self.afs_rad * RAD_TO_DEG:+.3f} deg, RTV '
                f'{self.yaw_moment_nm:+.0f} N m'
            )
        else:
            lines.append('  commands: none received on controller/command_stamped')
        return lines


def _age_ms(age_s: float) -> str:
    return 'never' if not math.isfinite(age_s) else f'{age_s * 1e3:.0f}'


@dataclass
class _Stats:
    """Running RMS and max-abs of two signals."""

    n: int = 0
    sum_sq: list[float] = field(default_factory=lambda: [0.0, 0.0])
    max_abs: list[float] = field(default_factory=lambda: [0.0, 0.0])

    def add(self, a: float, b: float) -> None:
        self.n += 1
        for i, v in enumerate((a, b)):
            self.sum_sq[i] += v * v
            self.max_abs[i] = max(self.max_abs[i], abs(v))

    def rms(self, i: int) -> float:
        return math.sqrt(self.sum_sq[i] / self.n) if self.n else math.nan


@dataclass
class TrackingReport:
    """Tracking of the stand-in tractor: true motion against the ideal tractor of the true
    inputs, sample by sample (the offline simulator's definition of the tracking error), and
    the error the controller measured.

    :meth:`on_motion` and :meth:`on_reference` take ``(stamp key, v_y m/s, yaw rate rad/s)``
    of ``odom`` and ``ground_truth/reference``: sim_node stamps both with the same simulated
    time, so a pair is exact whatever order they arrive in.
    """

    truth: _Stats = field(default_factory=_Stats)
    measured: _Stats = field(default_factory=_Stats)
    t_sim_s: float = 0.0
    _motion: dict[object, tuple[float, float]] = field(default_factory=dict)
    _reference: dict[object, tuple[float, float]] = field(default_factory=dict)

    def on_motion(self, key: object, t_s: float, v_y_mps: float, yaw_rate_rps: float) -> None:
        self.t_sim_s = max(self.t_sim_s, t_s)
        self._pair(key, (v_y_mps, yaw_rate_rps), self._motion, self._reference, +1.0)

    def on_reference(self, key: object, v_y_mps: float, yaw_rate_rps: float) -> None:
        self._pair(key, (v_y_mps, yaw_rate_rps), self._reference, self._motion, -1.0)

    def on_controller_error(self, e_y_mps: float, e_z_rps: float) -> None:
        self.measured.add(e_y_mps, e_z_rps)

    def _pair(
        self, key: object, value: tuple[float, float], mine: dict, other: dict, sign: float
    ) -> None:
        peer = other.pop(key, None)
        if peer is None:
            mine[key] = value
            return
        self.truth.add(sign * (value[0] - peer[0]), sign * (value[1] - peer[1]))

    def summary(self) -> list[str]:
        t = self.truth
        if t.n == 0:
            return ['stand-in tracking: no paired samples of odom and ground_truth/reference']
        lines = [
            f'stand-in tracking over {self.t_sim_s:.2f} s simulated ({t.n} ticks; true '
            'motion against the ideal tractor of the true inputs):',
            f'  lateral velocity error  RMS {t.rms(0):.3e} m/s   max {t.max_abs[0]:.3e} m/s',
            f'  yaw rate error          RMS {t.rms(1):.3e} rad/s max {t.max_abs[1]:.3e} rad/s',
        ]
        m = self.measured
        if m.n:
            lines.append(
                f'  error the controller measured ({m.n} law evaluations): RMS e_y '
                f'{m.rms(0):.3e} m/s, RMS e_z {m.rms(1):.3e} rad/s'
            )
        return lines

    def metrics(self) -> dict[str, float]:
        """The figures of :meth:`summary` by name (SI units)."""
        t, m = self.truth, self.measured
        return {
            'ticks': t.n,
            'rms_e_y_mps': t.rms(0),
            'max_abs_e_y_mps': t.max_abs[0],
            'rms_e_z_rps': t.rms(1),
            'max_abs_e_z_rps': t.max_abs[1],
            'controller_rms_e_y_mps': m.rms(0),
            'controller_rms_e_z_rps': m.rms(1),
            'simulated_s': self.t_sim_s,
        }
