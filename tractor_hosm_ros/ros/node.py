"""The base of every node of the graph: publish counts, guarded callbacks, orderly ends."""

from __future__ import annotations

from typing import Any, Callable

from rclpy.node import Node

from ..core.errors import ExitCode
from ..core.params import Config
from ..core.topics import RUN_CONFIG
from .qos import CONFIG_QOS


class Finished(Exception):
    """Raised inside a callback to end the spin with exit status ``code``."""

    def __init__(self, code: int = ExitCode.OK) -> None:
        super().__init__(code)
        self.code = code


class GraphNode(Node):
    """A node that counts what it publishes, per topic (reported when it exits), and whose
    callbacks never raise into the executor.

    The counts let a test compare what the graph published with what a bag holds. An exception
    in a subscription, timer or service callback (``Finished`` ending a run, a core error) is
    kept in :attr:`failure` and re-raised by :func:`spin` from the main loop: rclpy's events
    executor hangs when a callback raises, and a callback is the wrong place to unwind a node.
    """

    def __init__(self, name: str, **kwargs: Any) -> None:
        self.published: dict[str, int] = {}
        self.failure: BaseException | None = None
        super().__init__(name, **kwargs)

    def _guarded(self, callback: Callable[..., Any], *args: Any) -> Any:
        """Run ``callback(*args)`` unless the node failed already; keep its exception."""
        if self.failure is None:
            try:
                return callback(*args)
            except BaseException as err:  # noqa: B036  re-raised by spin()
                self.failure = err
        return None

    # Explicit arities: rclpy inspects a callback's signature (a subscription callback that
    # takes two arguments also gets the message info).
    def create_subscription(
        self,
        msg_type,
        topic,
        callback,
        qos_profile,  # type: ignore[override]
        **kwargs,
    ):
        return super().create_subscription(
            msg_type, topic, lambda msg: self._guarded(callback, msg), qos_profile, **kwargs
        )

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):  # type: ignore[override]
        return super().create_timer(
            timer_period_sec, lambda: self._guarded(callback), *args, **kwargs
        )

    def create_service(self, srv_type, srv_name, callback, **kwargs):  # type: ignore[override]
        def guarded(request: Any, response: Any) -> Any:
            result = self._guarded(callback, request, response)
            return response if result is None else result  # a failed call still answers

        return super().create_service(srv_type, srv_name, guarded, **kwargs)

    def create_publisher(self, msg_type, topic, qos_profile, **kwargs):  # type: ignore[override]
        pub = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        name = pub.topic_name
        counts = self.published
        counts[name] = 0
        send = pub.publish

        def publish(msg: Any) -> None:
            send(msg)
            counts[name] += 1

        pub.publish = publish  # type: ignore[method-assign]
        return pub

    def finish_when_delivered(self, timeout_s: float = 10.0) -> None:
        """End the node (``Finished(exit_code)``) once every matched reader has acknowledged
        what it published, or after ``timeout_s`` with a warning naming the topics.

        A reliable sample lost on the way is repaired only at the writer's next heartbeat
        (seconds apart), so the last ticks of a run need this wait, not a fixed pause.
        """
        import time

        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout_s
        late = [
            pub.topic_name
            for pub in self.publishers
            if not pub.wait_for_all_acked(
                Duration(nanoseconds=int(max(0.0, deadline - time.monotonic()) * 1e9))
            )
        ]
        if late:
            self.get_logger().warning(
                f'exiting with unacknowledged messages on {", ".join(late)} after {timeout_s:g} s'
            )
        raise Finished(getattr(self, 'exit_code', ExitCode.OK))

    def publish_config(self, cfg: Config) -> None:
        """Latch the run's configuration (YAML) on ``controller/config``."""
        import yaml
        from std_msgs.msg import String

        from ..core.params import to_mapping

        pub = self.create_publisher(String, RUN_CONFIG, CONFIG_QOS)
        pub.publish(String(data=yaml.safe_dump(to_mapping(cfg), sort_keys=False)))
        self._config_pub = pub


def report_published(node: Node | None, name: str) -> None:
    """Print the node's per-topic publish counts as one JSON line (read by tests)."""
    import json

    counts = getattr(node, 'published', None)
    if counts is not None:
        print(f'[{name}] published {json.dumps(counts, sort_keys=True)}', flush=True)
