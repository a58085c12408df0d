"""The launcher's start-up: what it waits for before sim_node's first tick, and what it says
while it waits (doc/graph.md, *Start-up*).

The launcher starts sim_node last, once its observers see every other node's writers: the
run logger's reader of each topic it assembles has a matched writer, and the recorder lists
each topic to record in its status on /diagnostics (it subscribes to a topic once it has
discovered a writer of it). The topics are the ones each node publishes in the run's
controller mode (:meth:`~..nodes.registry.NodeInfo.topics`): a topic a node does not publish
in that mode would never appear, and the launcher would wait for it until its timeout.

While it waits, the status line names, per node, what is missing and at which end: the node
is not in the graph yet, it has no writer on a topic yet, or its writer is there but the
run logger's reader has not matched it or the recorder has not subscribed to it.
"""

from __future__ import annotations

from typing import Any, Callable

NO_WRITER = 'no writer yet on'
NOT_MATCHED = "the run logger's reader not matched on"
NOT_SUBSCRIBED = 'recorder_node not subscribed to'
ABSENT = 'not in the graph yet'


class StartupWatch:
    """The start condition of sim_node and its description by node, topic and endpoint.

    Parameters
    ----------
    publishers
        ``{node: topics}``: what each started node other than sim_node publishes in this run
        (relative names, before remapping).
    remapped
        Absolute name of a topic after the launcher's remappings.
    graph
        A node of the launcher's, for graph queries (which nodes and writers exist).
    logger
        The run logger (:class:`~.run_logger.RunLogger`), or None: no rows are assembled.
    monitor
        The recorder's monitor (:class:`~.run_logger.RecorderMonitor`), or None.
    record_topics
        The topics the recorder records (None: every topic).
    """

    def __init__(
        self,
        publishers: dict[str, tuple[str, ...]],
        remapped: Callable[[str], str],
        graph: Any,
        logger: Any = None,
        monitor: Any = None,
        record_topics: list[str] | None = None,
    ) -> None:
        self.publishers = publishers
        self.remapped = remapped
        self.graph = graph
        self.logger = logger
        self.monitor = monitor
        wanted = None if not record_topics else {remapped(t) for t in record_topics}
        self.recorded = (
            {
                node: tuple(t for t in topics if wanted is None or remapped(t) in wanted)
                for node, topics in publishers.items()
            }
            if monitor is not None
            else {}
        )

    def _unmatched(self, node: str) -> list[str]:
        if self.logger is None:
            return []
        return list(self.logger.unmatched(self.publishers[node]))

    def _unrecorded(self, node: str) -> list[str]:
        if self.monitor is None:
            return []
        seen = self.monitor.topics
        return [t for t in self.recorded.get(node, ()) if self.remapped(t) not in seen]

    def ready(self) -> bool:
        """Whether every observer sees every writer it waits for (cheap: no graph query)."""
        return not any(self._unmatched(n) or self._unrecorded(n) for n in self.publishers)

    def pending(self) -> dict[str, dict[str, list[str]]]:
        """``{node: {why: [absolute topic, ...]}}`` of what is still missing; a node not in
        the graph yet (the recorder too) has the single reason :data:`ABSENT`."""
        present = {name for name, _ns in self.graph.get_node_names_and_namespaces()}
        out: dict[str, dict[str, list[str]]] = {}
        if self.monitor is not None and 'recorder_node' not in present:
            out['recorder_node'] = {ABSENT: []}
        for node in self.publishers:
            missing = dict.fromkeys(self._unmatched(node), NOT_MATCHED)
            for topic in self._unrecorded(node):
                missing.setdefault(topic, NOT_SUBSCRIBED)
            if not missing:
                continue
            if node not in present:
                out[node] = {ABSENT: []}
                continue
            reasons: dict[str, list[str]] = {}
            for topic, why in missing.items():
                name = self.remapped(topic)
                writers = [
                    w for w in self.graph.get_publishers_info_by_topic(name) if w.node_name == node
                ]
                reasons.setdefault(why if writers else NO_WRITER, []).append(name)
            # along the way a message takes: the node's writer, then the observers' readers
            out[node] = {
                why: reasons[why]
                for why in (NO_WRITER, NOT_MATCHED, NOT_SUBSCRIBED)
                if why in reasons
            }
        return out

    def describe(self) -> str:
        """``waiting for NODE, NODE (not in the graph yet), NODE (WHY TOPIC, ...; ...)``:
        what the start-up waits for."""
        pending = self.pending()
        absent = sorted(n for n, reasons in pending.items() if ABSENT in reasons)
        parts = [f'{", ".join(absent)} ({ABSENT})'] if absent else []
        for node, reasons in sorted(pending.items()):
            if node not in absent:
                parts.append(
                    f'{node} ('
                    + '; '.join(f'{why} {", ".join(topics)}' for why, topics in reasons.items())
                    + ')'
                )
        return 'waiting for ' + (', '.join(parts) if parts else 'the nodes to appear')


def first_tick_wait(graph: Any, tractor_twist: str, readers: int) -> str:
    """What sim_node's first tick waits for, as the launcher sees the graph: sim_node itself,
    the ``readers`` subscriptions on ``tractor_twist`` it counts, then its own matching and
    settle time."""
    present = {name for name, _ns in graph.get_node_names_and_namespaces()}
    if 'sim_node' not in present:
        return "waiting for sim_node's first tick (sim_node not in the graph yet)"
    seen = graph.count_subscribers(tractor_twist)
    if seen < readers:
        return (
            f"waiting for sim_node's first tick ({seen} of {readers} readers of "
            f'{tractor_twist} in the graph)'
        )
    return (
        f"waiting for sim_node's first tick (its {readers} readers of {tractor_twist} "
        'are in the graph; sim_node matches them, then waits settle_s)'
    )
