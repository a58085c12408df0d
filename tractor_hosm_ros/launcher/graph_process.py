"""All requested nodes in one process, spun by one executor (``launch --single-process``)."""

from __future__ import annotations

import argparse
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.parameter import Parameter

from ..core.errors import ConfigError, ExitCode, TractorHosmError
from ..nodes.registry import GRAPH_NODES, node_class
from ..ros.main import make_executor, spin
from ..ros.node import Finished, report_published


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    ros_args = argv[argv.index('--ros-args') :] if '--ros-args' in argv else []
    mine = argv[1 : len(argv) - len(ros_args)]
    parser = argparse.ArgumentParser(prog='graph_process', description=__doc__)
    parser.add_argument('nodes', nargs='+', choices=GRAPH_NODES)
    args = parser.parse_args(mine)
    rclpy.init(args=[argv[0], *ros_args])
    nodes = []
    code: int = ExitCode.OK
    try:
        for name in args.nodes:
            sim_time = Parameter('use_sim_time', value=name != 'sim_node')
            try:
                node = node_class(name)(parameter_overrides=[sim_time])
            except ConfigError as err:
                print(f'[{name}] error: refusing to start: {err}', file=sys.stderr, flush=True)
                return ExitCode.USAGE
            nodes.append(node)
        spin(make_executor(), nodes)
    except Finished as done:
        code = done.code
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except TractorHosmError as err:
        print(f'[graph_process] error: {err}', file=sys.stderr, flush=True)
        code = ExitCode.FAILED
    except Exception:
        if rclpy.ok():  # a shutdown racing the executor's wait set is an orderly stop
            raise
    finally:
        for node in nodes:
            report_published(node, node.get_name())
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    raise SystemExit(main())
