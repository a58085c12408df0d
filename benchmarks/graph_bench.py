"""ROS-graph benchmarks: bare rclpy round trip, the lockstep graph, the recorder.

Used by benchmarks/benchmarks.py (sections ``roundtrip``, ``graph``, ``recorder``); also runnable
alone: ``python benchmarks/graph_bench.py [--quick]``. Every measurement runs real processes on
its own DDS domain, localhost only, and cleans up after itself.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any

_DOMAIN = [150 + os.getpid() % 40]


EXECUTORS = ('events', 'single')  # tractor_hosm_ros.ros_common.make_executor


def _env(executor: str = 'events') -> dict[str, str]:
    _DOMAIN[0] += 1
    return {
        **os.environ,
        'ROS_DOMAIN_ID': str(_DOMAIN[0] % 230),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'PYTHONUNBUFFERED': '1',
        'TRACTOR_HOSM_EXECUTOR': executor,
    }


def _executor(context: Any, kind: str | None = None) -> Any:
    """The executor our nodes use (``TRACTOR_HOSM_EXECUTOR``), for a like-for-like round trip."""
    from tractor_hosm_ros.ros.main import make_executor

    return make_executor(context, kind)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


# --- bare round trip ------------------------------------------------------------------------


def _qos() -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1000,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def pong() -> None:
    """Echo every std_msgs/Float64 on ``ping`` back on ``pong`` (the other process)."""
    import rclpy
    from std_msgs.msg import Float64

    rclpy.init()
    node = rclpy.create_node('pong')
    pub = node.create_publisher(Float64, 'pong', _qos())
    node.create_subscription(Float64, 'ping', pub.publish, _qos())
    executor = _executor(None)
    executor.add_node(node)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def roundtrip(n: int = 3000, executor: str = 'events') -> dict[str, Any]:
    """Publish→subscribe round trip between two processes (Float64, the graph's QoS), both
    spinning ``executor`` as our nodes do."""
    import numpy as np
    import rclpy
    from std_msgs.msg import Float64

    env = _env(executor)
    proc = subprocess.Popen(
        [sys.executable, __file__, 'pong'],
        env=env,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('ping', context=ctx)
    got: list[float] = []
    node.create_subscription(Float64, 'pong', lambda m: got.append(m.data), _qos())
    pub = node.create_publisher(Float64, 'ping', _qos())
    ex = _executor(ctx, executor)
    ex.add_node(node)
    try:
        deadline = time.monotonic() + 30
        while (
            pub.get_subscription_count() == 0 or node.count_publishers('pong') == 0
        ) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        time.sleep(0.5)
        rtt = []
        for i in range(n + 100):
            t0 = time.perf_counter()
            pub.publish(Float64(data=float(i)))
            while len(got) <= i:
                ex.spin_once(timeout_sec=1.0)
            rtt.append(time.perf_counter() - t0)
        d = np.array(rtt[100:]) * 1e3
        return {
            'n': n,
            'executor': executor,
            'p50_ms': float(np.percentile(d, 50)),
            'p90_ms': float(np.percentile(d, 90)),
            'p99_ms': float(np.percentile(d, 99)),
            'mean_ms': float(d.mean()),
        }
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        _stop(proc)


# --- the lockstep graph ---------------------------------------------------------------------


def graph(
    duration_s: float = 5.0, single: bool = False, executor: str = 'events'
) -> dict[str, Any]:
    """The paper graph at 1 kHz lockstep: ticks per second, real-time factor, tick latency."""
    env = _env(executor)
    with tempfile.TemporaryDirectory(prefix='tractor_bench_') as tmp:
        out = subprocess.run(
            [
                sys.executable,
                '-m',
                'tractor_hosm_ros.cli.main',
                'launch',
                '--duration',
                str(duration_s),
                '--no-rows',
                '--log-dir',
                tmp,
                *(['--single-process'] if single else []),
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=3600,
        )
        if out.returncode != 0:
            raise RuntimeError(out.stdout + out.stderr)
        log = pathlib.Path(tmp, 'graph.log' if single else 'sim_node.log').read_text()
    m = re.search(r'scenario done: (\d+) ticks, [\d.e+-]+ s simulated in ([\d.]+) s wall', log)
    q = re.search(r'tick wall time ms (\{.*\})', log)
    if not (m and q):
        raise RuntimeError(f'no timing in the sim_node log:\n{log[-2000:]}')
    ticks, wall = int(m.group(1)), float(m.group(2))
    return {
        'processes': 'single' if single else 'multi',
        'executor': executor,
        'ticks': ticks,
        'wall_s': wall,
        'ticks_per_s': ticks / wall,
        'real_time_factor': ticks * 1e-3 / wall,
        'tick_ms': json.loads(q.group(1)),
    }


# --- the recorder ---------------------------------------------------------------------------


def _flood(rate_hz: float, seconds: float, topics: int, env: dict[str, str]) -> int:
    """Publish TwistStamped on ``topics`` topics at ``rate_hz`` messages/s in total."""
    import rclpy
    from geometry_msgs.msg import TwistStamped

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('flood', context=ctx)
    pubs = [node.create_publisher(TwistStamped, f'flood/t{i}', _qos()) for i in range(topics)]
    try:
        deadline = time.monotonic() + 30
        while any(p.get_subscription_count() == 0 for p in pubs) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        per_ms = rate_hz / 1000.0
        sent, t0 = 0, time.perf_counter()
        msg = TwistStamped()
        while (elapsed := time.perf_counter() - t0) < seconds:
            due = int(elapsed * 1000.0 * per_ms)
            while sent < due:
                msg.twist.linear.x = float(sent)
                pubs[sent % topics].publish(msg)
                sent += 1
            time.sleep(0.0005)
        return sent
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def recorder(
    rates_hz: tuple[float, ...] = (5000, 10000, 20000), seconds: float = 5.0, topics: int = 10
) -> list[dict[str, Any]]:
    """Messages per second recorder_node keeps with zero loss (sent vs in the bag)."""
    from tractor_hosm_ros.bag import io as bag_io

    rows = []
    for rate in rates_hz:
        env = _env()
        with tempfile.TemporaryDirectory(prefix='tractor_bench_') as tmp:
            bag = pathlib.Path(tmp, 'bag')
            rec = subprocess.Popen(
                [
                    sys.executable,
                    '-m',
                    'tractor_hosm_ros.nodes.recorder_node',
                    '--ros-args',
                    '-p',
                    f'bag_path:={bag}',
                    '-p',
                    'topics:=' + ','.join(f'/flood/t{i}' for i in range(topics)),
                ],
                env=env,
                start_new_session=True,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            try:
                sent = _flood(rate, seconds, topics, env)
                time.sleep(3.0)  # let it drain
            finally:
                _stop(rec)
            got = bag_io.info(bag)['message_count']
        rows.append(
            {
                'offered_msgs_per_s': rate,
                'sent': sent,
                'in_bag': got,
                'sent_per_s': sent / seconds,
                'lost': sent - got,
            }
        )
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument('what', nargs='?', default='all', choices=('all', 'pong'))
    p.add_argument('--quick', action='store_true')
    a = p.parse_args()
    if a.what == 'pong':
        pong()
        return
    print(
        json.dumps(
            {
                'roundtrip': [roundtrip(500 if a.quick else 3000, e) for e in EXECUTORS],
                'graph': [
                    graph(2.0 if a.quick else 5.0, s, e) for e in EXECUTORS for s in (False, True)
                ],
                'recorder': recorder((5000,) if a.quick else (5000, 10000, 20000)),
            },
            indent=2,
        )
    )


if __name__ == '__main__':
    main()
