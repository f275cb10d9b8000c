"""What the ROS master knows: who publishes what, which nodes are alive, parameters.

Plain XML-RPC calls to the master (the ROS 1 master API), no rospy, so a command can check
the graph before it starts a node of its own::

    g = MasterClient(uri)
    g.answers()                     # bool
    g.publishers("/ardrone1/cmd_vel") -> tuple of node names
    g.topic_types() -> {"/tf": "tf2_msgs/TFMessage", ...}
    g.node_alive("/testbed_serve") -> bool
    g.get_param("/use_sim_time", default=False)
"""

from __future__ import annotations

import contextlib
import os
import socket
import xmlrpc.client
from dataclasses import dataclass
from typing import Any

DEFAULT_MASTER_URI = "http://localhost:11311/"
CALLER_ID = "/testbed_graph"


class MasterCallError(RuntimeError):
    """The master refused a call (its status message is the text)."""


def master_uri_from_env() -> str:
    """``ROS_MASTER_URI``, or ROS's default ``http://localhost:11311/``."""
    return os.environ.get("ROS_MASTER_URI") or DEFAULT_MASTER_URI


@dataclass(frozen=True)
class MasterClient:
    """Calls to the master at ``uri``, each with a ``timeout_s`` socket timeout."""

    uri: str
    timeout_s: float = 2.0

    def _call(self, uri: str, method: str, *args: Any) -> Any:
        old = socket.getdefaulttimeout()
        socket.setdefaulttimeout(self.timeout_s)
        try:
            reply: Any = getattr(xmlrpc.client.ServerProxy(uri), method)(CALLER_ID, *args)
        finally:
            socket.setdefaulttimeout(old)
        code, msg, value = reply
        if code != 1:
            raise MasterCallError(f"{method}: {msg}")
        return value

    def call(self, method: str, *args: Any) -> Any:
        """One master API call; its value (raises OSError when the master does not answer)."""
        return self._call(self.uri, method, *args)

    def answers(self) -> bool:
        """Whether the master answers."""
        try:
            self.call("getPid")
        except (OSError, xmlrpc.client.Error, MasterCallError):
            return False
        return True

    def system_state(self) -> tuple[dict[str, tuple[str, ...]], dict[str, tuple[str, ...]]]:
        """``(publishers, subscribers)``: topic -> node names."""
        pubs, subs, _services = self.call("getSystemState")
        return (
            {t: tuple(nodes) for t, nodes in pubs},
            {t: tuple(nodes) for t, nodes in subs},
        )

    def publishers(self, topic: str) -> tuple[str, ...]:
        """The nodes publishing ``topic``."""
        return self.system_state()[0].get(topic, ())

    def topic_types(self) -> dict[str, str]:
        """Every topic the master knows (published or subscribed) and its type."""
        return {t: ty for t, ty in self.call("getTopicTypes")}

    def node_uri(self, node: str) -> str | None:
        """The XML-RPC URI of ``node`` (None when the master does not know it)."""
        try:
            uri: str = self.call("lookupNode", node)
        except MasterCallError:
            return None
        return uri

    def node_alive(self, node: str) -> bool:
        """Whether ``node`` is registered and answers.

        Whether ``node`` is registered and its own XML-RPC server answers (a node killed
        hard leaves its registrations behind: those are stale, not alive).
        """
        uri = self.node_uri(node)
        if uri is None:
            return False
        try:
            self._call(uri, "getPid")
        except (OSError, xmlrpc.client.Error, MasterCallError):
            return False
        return True

    def get_param(self, name: str, default: Any = None) -> Any:
        """The parameter ``name`` on the master, or ``default``."""
        try:
            return self.call("getParam", name)
        except MasterCallError:
            return default

    def set_param(self, name: str, value: Any) -> None:
        """Set the parameter ``name`` on the master."""
        self.call("setParam", name, value)

    def delete_param(self, name: str) -> None:
        """Delete the parameter ``name`` (nothing if it is not set)."""
        with contextlib.suppress(MasterCallError):
            self.call("deleteParam", name)
