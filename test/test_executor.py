"""A callback that raises ends the node through ros.main.spin, with either executor.

rclpy's events executor hangs (busy, deaf to SIGTERM) when a callback raises into it; GraphNode
keeps the exception and spin() re-raises it from the main loop. The cases of one executor
run one after the other in a process of their own, each with a fresh rclpy context, under a
timeout, so a regression shows as a failure (naming the cases that passed), not as a hung
test session.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
from graph_tools import assert_no_orphans, graph_env

SCRIPT = textwrap.dedent("""
    import sys, time
    import rclpy
    from std_msgs.msg import Float64
    from std_srvs.srv import SetBool
    from tractor_hosm_ros.ros.main import make_executor, spin
    from tractor_hosm_ros.ros.node import Finished, GraphNode
    from tractor_hosm_ros.core.errors import TractorHosmError

    kind = sys.argv[1]

    def case(where):
        rclpy.init()
        class Faulty(GraphNode):
            def __init__(self):
                super().__init__('faulty')
                self.calls = 0
                self.asked = False
                if where == 'timer':
                    self.create_timer(0.05, self.fail)
                elif where == 'subscription':
                    pub = self.create_publisher(Float64, 'faulty/x', 10)
                    self.create_subscription(Float64, 'faulty/x', lambda m: self.fail(), 10)
                    self.create_timer(0.05, lambda: pub.publish(Float64(data=1.0)))
                elif where == 'finished':
                    self.create_timer(0.05, self.finish)
                else:
                    self.create_service(SetBool, 'faulty/engage', lambda req, resp: self.fail())
                    self.client = self.create_client(SetBool, 'faulty/engage')
                    self.create_timer(0.05, self.call)

            def call(self):
                if self.client.service_is_ready() and not self.asked:
                    self.asked = True
                    self.client.call_async(SetBool.Request(data=True))

            def fail(self):
                self.calls += 1
                raise TractorHosmError(f'fault in a {where} callback')

            def finish(self):
                self.calls += 1
                raise Finished(3)

        node = Faulty()
        t0 = time.monotonic()
        try:
            spin(make_executor(kind=kind), [node])
            print('spin returned without the failure')
            sys.exit(1)
        except TractorHosmError as err:
            print(f'caught: {err}; callbacks {node.calls}; {time.monotonic() - t0:.2f} s')
        except Finished as done:
            print(f'finished {done.code}; callbacks {node.calls}')
        finally:
            node.destroy_node()
            rclpy.try_shutdown()

    for where in sys.argv[2:]:
        case(where)
        sys.stdout.flush()
""")


WHERE = ('timer', 'subscription', 'service', 'finished')


@pytest.mark.slow
@pytest.mark.parametrize('kind', ['events', 'single'])
def test_callback_failure_ends_spin(kind: str) -> None:
    env = graph_env()
    try:
        out = subprocess.run(
            [sys.executable, '-c', SCRIPT, kind, *WHERE],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        assert_no_orphans(env)
    assert out.returncode == 0, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == len(WHERE), out.stdout
    for where, line in zip(WHERE, lines):
        if where == 'finished':
            assert line == 'finished 3; callbacks 1', out.stdout
        else:
            # Raised once, re-raised by spin(); nothing ran after the failure.
            assert line.startswith(f'caught: fault in a {where} callback; callbacks 1;'), out.stdout
    # The executor never saw the exception: it logs none.
    assert 'Exception in' not in out.stderr and 'Traceback' not in out.stderr, out.stderr


def test_unknown_executor_is_refused() -> None:
    from tractor_hosm_ros.core.errors import ConfigError
    from tractor_hosm_ros.ros.main import make_executor

    with pytest.raises(ConfigError, match="TRACTOR_HOSM_EXECUTOR='multi': must be one of"):
        make_executor(kind='multi')
