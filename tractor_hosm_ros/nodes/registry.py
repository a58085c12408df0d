"""The one list of the package's nodes: names, classes, roles and what each publishes.

``setup.py`` (one executable per node), the launcher, the single-process graph and the
packaging test all read this list, so a node is added in one place. Node name = module name =
executable name (``ros2 run tractor_hosm_ros sim_node``). This module imports nothing but the
standard library, so ``setup.py`` can read it without ROS.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

PACKAGE = 'tractor_hosm_ros'


@dataclass(frozen=True)
class NodeInfo:
    """One node of the package.

    Attributes
    ----------
    name
        Node, module and executable name.
    class_name
        The node class in ``tractor_hosm_ros.nodes.<name>``.
    summary
        One line for ``--help`` and the docs.
    publishes
        Topics it publishes in a simulated (lockstep) run, relative names.
    publishes_by_wire
        Topics it publishes with ``timing: by_wire`` on a tractor (empty: not a by-wire node).
    predictive_only
        Of those, the topics it publishes only with ``controller.mode: predictive`` (the
        observer's); a launcher that waits for them in another mode waits for nothing.
    in_graph
        One of the five nodes of the closed-loop graph (started by ``tractor-hosm launch``).
    subscribes
        Topics it reads in a simulated (lockstep) run of the default ``hosm`` mode, relative
        names, besides ``/clock`` (``test/test_graph.py`` compares them with a built node's
        subscriptions; ``doc/graph.png`` is drawn from them).
    """

    name: str
    class_name: str
    summary: str
    publishes: tuple[str, ...]
    publishes_by_wire: tuple[str, ...] = ()
    predictive_only: tuple[str, ...] = ()
    in_graph: bool = True
    subscribes: tuple[str, ...] = ()

    @property
    def module(self) -> str:
        return f'{PACKAGE}.nodes.{self.name}'

    @property
    def by_wire(self) -> bool:
        """Whether the node runs on a tractor's bus (``timing: by_wire``)."""
        return bool(self.publishes_by_wire)

    def topics(self, mode: str, by_wire: bool = False) -> tuple[str, ...]:
        """The topics it publishes with ``controller.mode`` ``mode``, by wire or simulated."""
        base = self.publishes_by_wire if by_wire and self.by_wire else self.publishes
        return tuple(t for t in base if mode == 'predictive' or t not in self.predictive_only)


_OBSERVER = ('estimator/tractor_twist', 'estimator/chi2_std')
_ESTIMATOR = ('estimator/chi1', 'estimator/chi2') + _OBSERVER
_CONTROLLER_COMMON = (
    'afs/steer_angle_cmd',
    'rtv/yaw_moment_cmd',
    'controller/tracking_error',
    'controller/nominal_error_rate',
    'controller/config',
)

NODES: dict[str, NodeInfo] = {
    n.name: n
    for n in (
        NodeInfo(
            'sim_node',
            'SimNode',
            'tractor-implement plant simulator, owner of simulated time',
            (
                '/clock',
                'tractor/twist',
                'tractor/accel',
                'implement/twist',
                'hitch_angle',
                'odom',
                'ground_truth/delta',
                'ground_truth/implement_twist',
                'ground_truth/hitch_angle',
                'ground_truth/actuators',
                'ground_truth/conditions',
                'ground_truth/reference',
                'ground_truth/estimate_error',
            ),
            subscribes=(
                'ground_truth/road_wheel_angle',
                'afs/steer_angle_cmd',
                'afs/lateral_force',
                'rtv/yaw_moment_cmd',
                'estimator/tractor_twist',
            ),
        ),
        NodeInfo(
            'steer_node',
            'SteerNode',
            "the driver's steering (double step, step, ramp, sine, "
            'chirp, CSV profile) and its sensor',
            (
                'ground_truth/road_wheel_angle',
                'driver/road_wheel_angle',
                'driver/steering_wheel_angle',
            ),
        ),  # each tick on /clock
        NodeInfo(
            'reference_node',
            'ReferenceNode',
            'ideal-tractor reference model',
            ('reference/twist', 'reference/accel'),
            ('reference/twist', 'reference/accel'),
            subscribes=('driver/road_wheel_angle', 'tractor/twist'),
        ),
        NodeInfo(
            'estimator_node',
            'EstimatorNode',
            'super-twisting (HOSM) estimator of the lumped '
            "uncertainty, or the predictive law's observer",
            _ESTIMATOR,
            _ESTIMATOR,
            predictive_only=_OBSERVER,
            subscribes=('tractor/twist', 'reference/twist', 'controller/nominal_error_rate'),
        ),
        NodeInfo(
            'controller_node',
            'ControllerNode',
            'control law and actuator limits; by wire: behind the safety gate',
            _CONTROLLER_COMMON + ('afs/lateral_force',),
            _CONTROLLER_COMMON
            + ('controller/engaged', 'controller/command_stamped', '/diagnostics'),
            subscribes=(
                'tractor/twist',
                'implement/twist',
                'hitch_angle',
                'driver/road_wheel_angle',
                'reference/twist',
                'reference/accel',
                'estimator/chi2',
            ),
        ),
        NodeInfo(
            'recorder_node',
            'RecorderNode',
            'records topics into a rosbag2 bag (MCAP)',
            (),
            in_graph=False,
        ),
        NodeInfo(
            'foxglove_node',
            'FoxgloveNode',
            'serves the topics live to Foxglove (WebSocket, ROS 2 schemas, CDR)',
            (),
            in_graph=False,
        ),
        NodeInfo(
            'replay_node',
            'ReplayNode',
            'plays a bag back (wall clock or lockstep)',
            (),
            in_graph=False,
        ),
    )
}
"""Every node, in the order the docs list them."""

GRAPH_NODES: tuple[str, ...] = tuple(n for n, info in NODES.items() if info.in_graph)
"""The closed-loop graph, in tick order (plant, driver, reference, estimator, controller)."""

BY_WIRE_NODES: tuple[str, ...] = tuple(n for n, info in NODES.items() if info.by_wire)
"""What runs on a tractor: reference, estimator (``hosm`` only) and controller."""


def node_class(name: str) -> Any:
    """The node class of ``name`` (imports its module, and with it rclpy)."""
    info = NODES[name]
    return getattr(importlib.import_module(info.module), info.class_name)
