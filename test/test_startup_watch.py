"""What the launcher's start-up waits for, and how it says so: per node, which topic and at
which end (the node absent, its writer missing, the run logger's reader unmatched, the
recorder not subscribed). A fake graph stands in for DDS; no ROS."""

from __future__ import annotations

import pathlib
import re
from types import SimpleNamespace

from tractor_hosm_ros.launcher.launch import STARTUP_MEASURED_S, STARTUP_NOTE
from tractor_hosm_ros.launcher.startup import StartupWatch, first_tick_wait

DOC = pathlib.Path(__file__).resolve().parent.parent / 'doc'

PUBLISHERS = {
    'steer_node': ('driver/road_wheel_angle',),
    'estimator_node': ('estimator/chi1', 'estimator/chi2'),
    'controller_node': ('afs/steer_angle_cmd', 'rtv/yaw_moment_cmd'),
}


class FakeGraph:
    """The graph as the launcher's node sees it: nodes, writers by topic, readers."""

    def __init__(self, nodes: set[str], writers: dict[str, set[str]], readers: int = 0) -> None:
        self.nodes, self.writers, self.readers = nodes, writers, readers

    def get_node_names_and_namespaces(self):
        return [(n, '/') for n in self.nodes]

    def get_publishers_info_by_topic(self, topic):
        return [SimpleNamespace(node_name=n) for n in self.writers.get(topic, ())]

    def count_subscribers(self, _topic):
        return self.readers


class FakeLogger:
    def __init__(self, unmatched: set[str]) -> None:
        self.missing = unmatched

    def unmatched(self, topics):
        return [t for t in topics if t in self.missing]


def remapped(topic: str) -> str:
    return '/' + topic.lstrip('/')


def test_ready_only_when_every_observer_sees_every_writer():
    graph = FakeGraph(set(PUBLISHERS), {})
    monitor = SimpleNamespace(
        topics={
            '/driver/road_wheel_angle',
            '/estimator/chi1',
            '/estimator/chi2',
            '/afs/steer_angle_cmd',
        }
    )
    watch = StartupWatch(PUBLISHERS, remapped, graph, FakeLogger(set()), monitor)
    assert not watch.ready()  # the recorder lacks /rtv/yaw_moment_cmd
    monitor.topics.add('/rtv/yaw_moment_cmd')
    assert watch.ready()
    watch.logger = FakeLogger({'estimator/chi2'})
    assert not watch.ready()


def test_the_status_names_node_topic_and_endpoint():
    graph = FakeGraph(
        {'steer_node', 'estimator_node', 'recorder_node'}, {'/estimator/chi1': {'estimator_node'}}
    )
    monitor = SimpleNamespace(topics={'/driver/road_wheel_angle', '/estimator/chi2'})
    watch = StartupWatch(PUBLISHERS, remapped, graph, FakeLogger({'estimator/chi2'}), monitor)
    assert watch.describe() == (
        'waiting for controller_node (not in the graph yet), '
        # chi2: no writer at all; chi1: the writer is there, the recorder has not subscribed
        'estimator_node (no writer yet on /estimator/chi2; recorder_node not subscribed to '
        '/estimator/chi1)'
    )


def test_the_recorder_itself_may_be_what_the_start_up_waits_for():
    graph = FakeGraph(set(PUBLISHERS), {'/driver/road_wheel_angle': {'steer_node'}})
    monitor = SimpleNamespace(topics=set())
    watch = StartupWatch({'steer_node': PUBLISHERS['steer_node']}, remapped, graph, None, monitor)
    assert watch.describe() == (
        'waiting for recorder_node (not in the graph yet), '
        'steer_node (recorder_node not subscribed to '
        '/driver/road_wheel_angle)'
    )
    graph.nodes.add('recorder_node')
    assert watch.describe() == (
        'waiting for steer_node (recorder_node not subscribed to /driver/road_wheel_angle)'
    )
    monitor.topics.add('/driver/road_wheel_angle')
    assert watch.ready()


def test_recorded_topics_follow_the_recorders_list_and_the_remappings():
    """--record-topics: the start-up waits for the recorder on those topics only; a remapped
    topic is waited for under its new name."""
    graph = FakeGraph(set(PUBLISHERS) | {'recorder_node'}, {})
    monitor = SimpleNamespace(topics={'/bus/chi1'})

    def remap(topic: str) -> str:
        return '/bus/chi1' if topic == 'estimator/chi1' else remapped(topic)

    watch = StartupWatch(PUBLISHERS, remap, graph, None, monitor, record_topics=['estimator/chi1'])
    assert watch.ready()
    watch = StartupWatch(PUBLISHERS, remap, graph, None, monitor, record_topics=['/bus/chi2'])
    assert watch.ready()  # no started node publishes it: nothing to wait for


def test_what_the_first_tick_waits_for():
    twist, readers = '/tractor/twist', 6
    graph = FakeGraph(set(PUBLISHERS), {})
    assert first_tick_wait(graph, twist, readers).endswith('(sim_node not in the graph yet)')
    graph.nodes.add('sim_node')
    graph.readers = 4
    assert first_tick_wait(graph, twist, readers).endswith(
        '(4 of 6 readers of /tractor/twist in the graph)'
    )
    graph.readers = 6
    assert 'its 6 readers of /tractor/twist are in the graph' in first_tick_wait(
        graph, twist, readers
    )


def test_the_consoles_start_up_claim_is_the_measured_one():
    """The console's note quotes the larger median and the larger maximum of the start-up
    table in doc/benchmarks.md (this tree's columns, unrecorded and recorded), as does
    doc/graph.md."""
    text = (DOC / 'benchmarks.md').read_text(encoding='utf-8')
    table = text[text.index('<!-- startup:begin -->') : text.index('<!-- startup:end -->')]
    rows = {
        m.group(1): (float(m.group(2)), float(m.group(3)))
        for m in re.finditer(
            r'^\| (unrecorded|recorded)[^|]* \| ([\d.]+) \| ([\d.]+) \|', table, re.M
        )
    }
    assert set(rows) == {'unrecorded', 'recorded'}, table
    median = max(r[0] for r in rows.values())
    longest = max(r[1] for r in rows.values())
    assert STARTUP_MEASURED_S == (median, longest)
    claim = f'{median:.1f} s (median), at most {longest:.1f} s measured'
    assert claim in STARTUP_NOTE
    assert claim in ' '.join((DOC / 'graph.md').read_text(encoding='utf-8').split())
