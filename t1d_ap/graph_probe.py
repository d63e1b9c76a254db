"""A short-lived, endpoint-less ROS 2 participant that looks at one domain's graph.

The orchestrator uses it twice before a trial's time starts: to name the nodes already present
in a domain it was about to use (a user's own node there would cross-talk with the trial), and
to read what a controller of unknown make subscribes to and publishes, from which the trial's
graph contract is derived (:func:`t1d_ap.trial.graph_contract`).

It runs in the orchestrator's process, in an rclpy context of its own (one per trial thread):
no executor, no publisher, no subscription, no rosout, no parameter services, and the
orchestrator's signal handlers stay in place. The graph queries read rmw's graph cache, which
DDS discovery fills in the background.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from t1d_ros.environment import use_localhost_discovery

PROBE_NAME = 't1d_ap_graph_probe'
#: Topics every rclpy node has; they say nothing about what a node does.
HOUSEKEEPING = {'/rosout', '/parameter_events'}


@dataclass
class NodeEndpoints:
    """What some nodes subscribe to and publish: {topic: number of endpoints}."""

    nodes: list = field(default_factory=list)
    subscribes: dict = field(default_factory=dict)
    publishes: dict = field(default_factory=dict)

    def key(self):
        """Return a hashable summary (to see whether the set is still changing)."""
        return (tuple(self.nodes), tuple(sorted(self.subscribes.items())),
                tuple(sorted(self.publishes.items())))


class GraphProbe:
    """A participant in ``domain_id``; use as a context manager."""

    def __init__(self, domain_id: int):
        self.domain_id = domain_id
        self._context = rclpy.Context()
        use_localhost_discovery()   # rcl reads it in init (ROS_NOTES.md)
        rclpy.init(context=self._context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO,
                   args=['--ros-args', '--disable-external-lib-logs'])
        self._node: Node | None = rclpy.create_node(
            PROBE_NAME, context=self._context, enable_rosout=False,
            start_parameter_services=False)

    def close(self) -> None:
        """Leave the domain."""
        if self._node is not None:
            self._node.destroy_node()
            self._node = None
            self._context.try_shutdown()

    def _live_node(self) -> Node:
        if self._node is None:
            raise RuntimeError('the graph probe is closed')
        return self._node

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def nodes(self) -> list[str]:
        """Return the fully qualified names of the other nodes in the domain."""
        names = []
        for name, namespace in self._live_node().get_node_names_and_namespaces():
            if name == PROBE_NAME:
                continue
            names.append(namespace.rstrip('/') + '/' + name)
        return sorted(names)

    def topics(self) -> list[str]:
        """Return the topics with an endpoint in the domain (housekeeping topics excluded)."""
        return sorted(t for t, _ in self._live_node().get_topic_names_and_types()
                      if t not in HOUSEKEEPING)

    def endpoints(self, exclude=()) -> NodeEndpoints:
        """Return the endpoints of every node except ``exclude`` (fully qualified names)."""
        result = NodeEndpoints()
        node = self._live_node()
        for name, namespace in node.get_node_names_and_namespaces():
            full = namespace.rstrip('/') + '/' + name
            if name == PROBE_NAME or full in exclude:
                continue
            result.nodes.append(full)
            for table, by_node, by_topic in (
                    (result.subscribes, node.get_subscriber_names_and_types_by_node,
                     node.get_subscriptions_info_by_topic),
                    (result.publishes, node.get_publisher_names_and_types_by_node,
                     node.get_publishers_info_by_topic)):
                try:
                    topics = [t for t, _types in by_node(name, namespace) if t not in HOUSEKEEPING]
                except Exception:  # noqa: BLE001  (the node left between the two queries)
                    continue
                for topic in topics:
                    # The by-node query lists a topic once; a node may have two endpoints on it
                    # (an rclpy time source and its own /clock subscription).
                    mine = sum(1 for info in by_topic(topic)
                               if info.node_name == name and info.node_namespace == namespace)
                    table[topic] = table.get(topic, 0) + max(mine, 1)
        result.nodes.sort()
        return result

    def wait_for_foreign_nodes(self, timeout_s: float) -> list[str]:
        """Return the nodes seen within ``timeout_s`` (s), as soon as there is one."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = self.nodes()
            if found:
                return found
            time.sleep(0.02)
        return self.nodes()

    def wait_for_publisher(self, topic: str, timeout_s: float, settle_s: float,
                           alive=lambda: True) -> NodeEndpoints | None:
        """Wait until some node publishes ``topic``, then until its endpoints stop changing.

        Returns the endpoints of every node in the domain, or None when ``timeout_s`` (s)
        passed first or ``alive()`` turned false. ``settle_s`` (s): how long the set must stay
        the same (a node creates its endpoints one after another).
        """
        deadline = time.monotonic() + timeout_s
        last, since = None, 0.0
        while time.monotonic() < deadline and alive():
            seen = self.endpoints()
            if topic in seen.publishes:
                if seen.key() != last:
                    last, since = seen.key(), time.monotonic()
                elif time.monotonic() - since >= settle_s:
                    return seen
            time.sleep(0.02)
        return None

    @property
    def last_seen(self) -> NodeEndpoints:
        """Return the endpoints present now (for an error message)."""
        return self.endpoints()
