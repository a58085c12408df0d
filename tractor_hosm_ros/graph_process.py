"""All requested nodes in one process, spun by one executor (``launch --single-process``)."""

from __future__ import annotations

import argparse
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.parameter import Parameter

from . import ros_common as rc
from .core.errors import ConfigError, TractorHosmError

NODE_CLASSES = {
    'sim_node': ('tractor_hosm_ros.sim_node', 'SimNode'),
    'steer_node': ('tractor_hosm_ros.steer_node', 'SteerNode'),
    'reference_node': ('tractor_hosm_ros.reference_node', 'ReferenceNode'),
    'estimator_node': ('tractor_hosm_ros.estimator_node', 'EstimatorNode'),
    'controller_node': ('tractor_hosm_ros.controller_node', 'ControllerNode'),
}


def node_class(name: str):
    import importlib

    module, cls = NODE_CLASSES[name]
    return getattr(importlib.import_module(module), cls)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    mine = argv[1:len(argv) - len(ros_args)]
    parser = argparse.ArgumentParser(prog='graph_process', description=__doc__)
    parser.add_argument('nodes', nargs='+', choices=sorted(NODE_CLASSES))
    args = parser.parse_args(mine)
    rclpy.init(args=[argv[0], *ros_args])
    nodes = []
    code = rc.EXIT_OK
    try:
        for name in args.nodes:
            sim_time = Parameter('use_sim_time', value=name != 'sim_node')
            try:
                node = node_class(name)(parameter_overrides=[sim_time])
            except ConfigError as err:
                print(f'[{name}] error: refusing to start: {err}', file=sys.stderr, flush=True)
                return rc.EXIT_CONFIG
            nodes.append(node)
        rc.spin(rc.make_executor(), nodes)
    except rc.Finished as done:
        code = done.code
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except TractorHosmError as err:
        print(f'[graph_process] error: {err}', file=sys.stderr, flush=True)
        code = rc.EXIT_FAILED
    except Exception:
        if rclpy.ok():  # a shutdown racing the executor's wait set is an orderly stop
            raise
    finally:
        for node in nodes:
            rc.report_published(node, node.get_name())
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    raise SystemExit(main())
