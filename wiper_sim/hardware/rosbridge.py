"""The rosbridge connection both iiwa adapters share: connect, subscribe, publish, call, and wait with timeouts.

`RosbridgeLink` wraps one roslibpy `Ros` (rosbridge v2 JSON over WebSocket; the same protocol for ROS 1 and ROS 2,
only the type names differ: `geometry_msgs/PoseStamped` there, `geometry_msgs/msg/WrenchStamped` here). It keeps the
latest message of every subscribed topic with its arrival time, and every wait on it is bounded:

- `fresh(topic)` returns the latest message if it arrived within `max_state_age_s`, else waits up to `timeout_s` and
  raises `TimeoutError` naming the topic and the URL;
- a dropped connection: roslibpy reconnects by itself (and re-sends its subscriptions and advertisements); a wait
  allows `reconnect_timeout_s` for that, then raises `RosConnectionError` naming `ws://host:port`;
- `call(service, request)` raises `TimeoutError` naming the service when no answer comes within `timeout_s`, and
  `RosServiceError` when rosbridge answers with a failure (unknown service, an exception in the server).

Used by `iiwa_ros.IiwaRosArm` (iiwa_stack, ROS 1) and `lbr_fri_ros2.LbrFriRos2Arm` (lbr_fri_ros2_stack, ROS 2).
"""

from __future__ import annotations

import logging
import math
import threading
import time

LOGGER = logging.getLogger(__name__)


class RosConnectionError(ConnectionError):
    """rosbridge unreachable or the connection was lost; names the URL."""


class RosMessageError(ValueError):
    """A ROS message without the fields its type must have; names the topic and field."""


class RosServiceError(RuntimeError):
    """rosbridge answered a service call with a failure; names the service and carries rosbridge's text."""


class ControlModeError(RuntimeError):
    """The robot refused (or cannot make) a control mode switch; carries the robot's error text."""

    def __init__(self, message: str, robot_error: str):
        super().__init__(message)
        self.robot_error = robot_error


class LinkedArm:
    """What an Arm over a `RosbridgeLink` (in `self._link`, with its `url`) does at the end of its life: stop the
    robot (best effort), then close the link; usable as a context manager."""

    def close(self) -> None:
        """Stop (best effort), unsubscribe, unadvertise and close the connection (the reactor keeps running)."""
        if self._link.closed:
            return
        try:
            if self._link.connected:
                self.stop()
        except Exception as exc:  # noqa: BLE001 - closing must go on
            LOGGER.warning("%s %s: stop on close failed: %s", type(self).__name__, self.url, exc)
        self._link.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Latest:
    def __init__(self):
        self.msg = None
        self.t = -math.inf
        self.count = 0


class RosbridgeLink:
    """One rosbridge connection with a cache of the latest message per subscribed topic. Connects on construction.

    Args:
        host, port: rosbridge WebSocket.
        timeout_s: limit on every wait (connection, state messages, service answers).
        max_state_age_s: a message older than this is stale (the robot stopped publishing).
        reconnect_timeout_s: how long a wait lets roslibpy reconnect before raising RosConnectionError.
        transport: roslibpy transport ("twisted" default, "asyncio").
        owner: the adapter's name, for messages.
    """

    def __init__(self, host: str, port: int, timeout_s: float = 2.0, max_state_age_s: float = 0.5,
                 reconnect_timeout_s: float = 5.0, transport: str | None = None, owner: str = "RosbridgeLink"):
        import roslibpy

        self.roslibpy = roslibpy
        self.url = f"ws://{host}:{port}"
        self.owner = owner
        self.timeout_s = float(timeout_s)
        self.max_state_age_s = float(max_state_age_s)
        self.reconnect_timeout_s = float(reconnect_timeout_s)
        self._cond = threading.Condition()
        self._latest: dict[str, _Latest] = {}
        self._subscribers: dict[str, object] = {}
        self._publishers: dict[str, object] = {}
        self._connected = False
        self.closed = False
        self._lost_since: float | None = None
        self._ros = roslibpy.Ros(host=host, port=int(port), transport=transport)
        self._ros.on("close", self._on_close)
        try:
            self._ros.run(timeout=self.timeout_s)
        except Exception as exc:  # roslibpy.core.RosTimeoutError
            self._give_up_reconnecting()
            raise RosConnectionError(f"rosbridge at {self.url} not reachable within {self.timeout_s} s: {exc}") from exc
        self._connected = True

    @property
    def connected(self) -> bool:
        return self._connected

    # -- topics and services -----------------------------------------------------------------------------------
    def subscribe(self, name: str, msg_type: str) -> None:
        """Keep the latest message of `name` (type `msg_type`) for `fresh()`."""
        self._latest[name] = _Latest()
        topic = self.roslibpy.Topic(self._ros, name, msg_type, queue_length=1)
        topic.subscribe(lambda msg, _name=name: self._on_message(_name, msg))
        self._subscribers[name] = topic

    def advertise(self, name: str, msg_type: str) -> None:
        topic = self.roslibpy.Topic(self._ros, name, msg_type, queue_size=1)
        topic.advertise()
        self._publishers[name] = topic

    def publish(self, name: str, message: dict) -> None:
        """Publish on an advertised topic, after checking (or waiting for) the connection."""
        with self._cond:
            self.check_connection(f"publishing on {name}")
        self._publishers[name].publish(self.roslibpy.Message(message))

    def call(self, name: str, srv_type: str, request: dict, timeout_s: float | None = None):
        """Call a service; the answer's values (a dict). TimeoutError / RosServiceError name the service."""
        timeout_s = self.timeout_s if timeout_s is None else float(timeout_s)
        with self._cond:
            self.check_connection(f"service {name}")
        service = self.roslibpy.Service(self._ros, name, srv_type)
        try:
            return service.call(self.roslibpy.ServiceRequest(request), timeout=timeout_s)
        except self.roslibpy.core.RosTimeoutError as exc:
            raise TimeoutError(f"no answer from service {name} at {self.url} within {timeout_s} s") from exc
        except self.roslibpy.core.ServiceException as exc:
            raise RosServiceError(f"service {name} ({srv_type}) at {self.url} failed: {exc}") from exc

    # -- waiting ---------------------------------------------------------------------------------------------
    def fresh(self, name: str, newer_than: float = -math.inf, timeout_s: float | None = None,
              max_age_s: float | None = None) -> dict:
        """The latest message on `name`, received after `newer_than` and within `max_age_s` (max_state_age_s)."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        max_age_s = self.max_state_age_s if max_age_s is None else max_age_s
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                self.check_connection(f"topic {name}")
                latest = self._latest[name]
                now = time.monotonic()
                if latest.msg is not None and latest.t > newer_than and now - latest.t <= max_age_s:
                    return latest.msg
                if now >= deadline:
                    age = "never received" if latest.msg is None else f"last message {now - latest.t:.2f} s ago"
                    raise TimeoutError(f"no fresh message on topic {name} from {self.url} within {timeout_s} s "
                                       f"({age})")
                self._cond.wait(min(deadline - now, 0.05))

    def check_connection(self, what: str) -> None:
        """Call with the condition held (`with link.lock`): wait for a reconnect, or raise naming `what`."""
        if self.closed:
            raise RosConnectionError(f"{self.owner} for {self.url} is closed ({what})")
        if self._connected:
            return
        lost = self._lost_since or time.monotonic()
        while True:
            if self._ros.is_connected:  # roslibpy reconnected (it re-sends subscriptions by itself)
                self._connected, self._lost_since = True, None
                return
            remaining = lost + self.reconnect_timeout_s - time.monotonic()
            if remaining <= 0:
                raise RosConnectionError(
                    f"rosbridge connection to {self.url} lost while waiting for {what}; not back after "
                    f"{self.reconnect_timeout_s} s"
                )
            self._cond.wait(min(remaining, 0.05))

    @property
    def lock(self) -> threading.Condition:
        return self._cond

    # -- callbacks and closing ---------------------------------------------------------------------------------
    def _on_close(self, *_):
        with self._cond:
            if self._connected:
                self._lost_since = time.monotonic()
            self._connected = False
            self._cond.notify_all()
        if not self.closed:
            LOGGER.warning("rosbridge connection to %s lost; roslibpy reconnects", self.url)

    def _on_message(self, name: str, msg: dict) -> None:
        with self._cond:
            latest = self._latest[name]
            latest.msg, latest.t = msg, time.monotonic()
            latest.count += 1
            self._cond.notify_all()

    def _give_up_reconnecting(self) -> None:
        factory = getattr(self._ros, "factory", None)
        for method in ("stopTrying", "stop_trying"):
            if hasattr(factory, method):
                try:
                    getattr(factory, method)()
                except Exception:  # noqa: BLE001
                    pass

    def close(self) -> None:
        """Unsubscribe, unadvertise and close the connection (the reactor keeps running); idempotent."""
        if self.closed:
            return
        self.closed = True
        for topic in self._subscribers.values():
            topic.unsubscribe()
        for topic in self._publishers.values():
            topic.unadvertise()
        try:
            if self._connected:
                self._ros.close(timeout=self.timeout_s)
        except Exception as exc:  # noqa: BLE001
            LOGGER.warning("%s %s: close failed: %s", self.owner, self.url, exc)
        self._give_up_reconnecting()

