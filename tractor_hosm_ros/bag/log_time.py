"""Log time of a recorded message on the simulated clock: the tick it was published in.

A recorder that logs each message at its *receive* time on the simulated clock logs late as soon
as it falls behind the graph (its /clock lags as much as the rest). What a message belongs to is
the simulated time at which it was *published*. The middleware tells that moment on the
publisher's wall clock: the DDS source timestamp of every sample. /clock samples carry one too,
so the simulated time at which a message was published is the value of the latest /clock
published at or before it:

    log_time(m) = clock value c_j  with  j = max { i : source_ts(c_i) <= source_ts(m) }

This needs only that the publishers share the recorder host's clock, or one synchronised to
well under a period (true of a lockstep run: one machine). It is exact whatever the recorder's
backlog, and it is the same rule for stamped and unstamped topics.

A message can be placed once a /clock published *after* it has arrived: /clock comes from one
reliable writer, in order, so every earlier /clock has arrived by then. :class:`SimTimeMapper`
keeps the messages still waiting for that, and :meth:`SimTimeMapper.resolve` hands out those
that can be placed, in publication order. A message published before the first /clock the
recorder has seen is placed at that first /clock's time (at 0 in a run recorded from its start).
No rclpy here.
"""

from __future__ import annotations

import bisect
import struct
from dataclasses import dataclass
from typing import Any


def clock_ns_from_cdr(data: bytes) -> int:
    """Simulated time (ns) in a serialised ``rosgraph_msgs/msg/Clock`` (CDR, either endian)."""
    fmt = '<iI' if data[1] == 1 else '>iI'
    sec, nanosec = struct.unpack_from(fmt, data, 4)
    return int(sec) * 1_000_000_000 + int(nanosec)


@dataclass
class Pending:
    """A received message waiting for its log time."""

    source_ns: int  # publisher's wall clock when it was published (DDS source timestamp)
    received_ns: int  # recorder's wall clock when the middleware received it
    topic: Any
    data: bytes
    taken_s: float = 0.0  # recorder's monotonic clock when it took the message


class SimTimeMapper:
    """Place messages on the simulated clock by their source timestamps (module docstring)."""

    KEEP_CLOCKS = 100_000

    def __init__(self) -> None:
        self.clock_source_ns: list[int] = []
        self.clock_sim_ns: list[int] = []
        self.pending: list[Pending] = []
        self.placed_without_later_clock = 0

    def add_clock(self, source_ns: int, sim_ns: int) -> None:
        """A /clock sample (in the order the writer published them)."""
        if self.clock_source_ns and source_ns < self.clock_source_ns[-1]:
            # A second /clock publisher or a clock step back: keep the list sorted by source.
            i = bisect.bisect_right(self.clock_source_ns, source_ns)
            self.clock_source_ns.insert(i, source_ns)
            self.clock_sim_ns.insert(i, sim_ns)
            return
        self.clock_source_ns.append(source_ns)
        self.clock_sim_ns.append(sim_ns)

    def add(self, message: Pending) -> None:
        self.pending.append(message)

    def sim_ns_at(self, source_ns: int) -> int:
        """Value of the latest /clock published at or before ``source_ns``."""
        i = bisect.bisect_right(self.clock_source_ns, source_ns) - 1
        return self.clock_sim_ns[max(i, 0)]

    def resolve(
        self, all_pending: bool = False, taken_before_s: float | None = None
    ) -> list[tuple[int, Pending]]:
        """``(log_time_ns, message)`` of every message that can be placed, in publication
        order.

        ``all_pending`` places everything (at close: no /clock is still to come);
        ``taken_before_s`` also places messages taken before that time (``taken_s``) and still
        without a later /clock although /clock has been taken since (the clock has stopped: a
        paused or finished run).
        """
        if not self.clock_source_ns:
            if not all_pending:
                return []
            out = [(m.received_ns, m) for m in self.pending]  # no clock at all: receive time
            self.pending = []
            return out
        newest = self.clock_source_ns[-1]
        ready, waiting = [], []
        for m in self.pending:
            if m.source_ns < newest:
                ready.append(m)
            elif all_pending or (taken_before_s is not None and m.taken_s < taken_before_s):
                ready.append(m)
                self.placed_without_later_clock += 1
            else:
                waiting.append(m)
        self.pending = waiting
        ready.sort(key=lambda m: m.source_ns)
        out = [(self.sim_ns_at(m.source_ns), m) for m in ready]
        self._prune()
        return out

    def _prune(self) -> None:
        # Forget the oldest clocks once there are many (a message 100 000 ticks late would
        # be placed at the oldest clock kept).
        if len(self.clock_source_ns) > 2 * self.KEEP_CLOCKS:
            del self.clock_source_ns[: -self.KEEP_CLOCKS]
            del self.clock_sim_ns[: -self.KEEP_CLOCKS]
