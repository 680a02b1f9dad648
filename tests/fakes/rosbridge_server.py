"""A local rosbridge v2 WebSocket server for adapter tests: the protocol, the life cycle and the test controls.

A real WebSocket server (the `websockets` library, asyncio in a background thread, bound to 127.0.0.1 on a free
port) speaking the rosbridge v2 JSON protocol as roslibpy uses it, for ROS 1 and ROS 2 alike:
- client -> server: `advertise`, `unadvertise`, `publish`, `subscribe`, `unsubscribe`, `call_service`
  (roslibpy sends nothing else on connect; it re-sends its subscribe/advertise messages after a reconnect);
- server -> client: `publish` (topic data), `service_response` (id, service, values, result),
  `status` (level error) for protocol errors, as rosbridge does.

A robot fake subclasses `RosbridgeServer` and fills in `STATE_TYPES` (what may be subscribed), `COMMAND_TYPES`
(what may be advertised), `STACK` (its name in error texts), `_command(topic, msg)`, `_answer(service, args)`,
`_integrate(dt)` and `_state_messages(extra)`. Everything it saw is kept in `received` and every protocol violation in
`errors`; `drop_connections()` aborts every client (optionally refusing reconnects for a while).
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time


class RosbridgeServer:
    """Start with `with Fake() as bridge:`; connect to `bridge.host`, `bridge.port`."""

    STATE_TYPES: dict[str, str] = {}
    COMMAND_TYPES: dict[str, str] = {}
    STACK = "the robot"

    def __init__(self, namespace: str, rate_hz: float = 100.0, host: str = "127.0.0.1"):
        self.ns = namespace.rstrip("/")
        self.rate_hz = rate_hz
        self.host = host
        self.port = 0
        self.lock = threading.Lock()
        self.received: list[dict] = []
        self.errors: list[str] = []
        self.service_requests: list[dict] = []
        self.service_delay_s = 0.0
        self.publishing = True
        self.accepting = True
        self.connections = 0
        self._clients: set = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stop_future = None

    # -- names -----------------------------------------------------------------------------------------------
    def topic(self, relative: str) -> str:
        return f"{self.ns}/{relative}"

    # -- life cycle --------------------------------------------------------------------------------------------
    def start(self) -> RosbridgeServer:
        self._thread = threading.Thread(target=self._run, name="fake-rosbridge", daemon=True)
        self._thread.start()
        if not self._ready.wait(5.0):
            raise RuntimeError("fake rosbridge did not start within 5 s")
        return self

    def stop(self) -> None:
        if self._loop is not None and self._stop_future is not None:
            self._loop.call_soon_threadsafe(self._stop_future.set_result, None)
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def __enter__(self) -> RosbridgeServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        import websockets
        from websockets.asyncio.server import serve

        self._loop = asyncio.get_running_loop()
        self._stop_future = self._loop.create_future()

        def process_request(connection, request):
            if not self.accepting:
                return connection.respond(503, "fake rosbridge refuses connections\n")
            return None

        async with serve(self._handle, self.host, 0, process_request=process_request, ping_interval=None,
                         compression=None) as server:
            self.port = server.sockets[0].getsockname()[1]
            ticker = asyncio.create_task(self._tick())
            self._ready.set()
            await self._stop_future
            ticker.cancel()
            for ws in list(self._clients):
                ws.transport.abort()
        del websockets

    # -- test controls ------------------------------------------------------------------------------------------
    def drop_connections(self, refuse_for_s: float = 0.0) -> None:
        """Abort every client's TCP connection; refuse new ones for `refuse_for_s` (math.inf: for good)."""
        def _drop():
            if refuse_for_s > 0:
                self.accepting = False
                if math.isfinite(refuse_for_s):
                    self._loop.call_later(refuse_for_s, setattr, self, "accepting", True)
            for ws in list(self._clients):
                ws.transport.abort()
        self._loop.call_soon_threadsafe(_drop)

    def wait_connected(self, n: int = 1, timeout_s: float = 5.0) -> None:
        deadline = time.monotonic() + timeout_s
        while len(self._clients) < n:
            if time.monotonic() > deadline:
                raise TimeoutError(f"fewer than {n} rosbridge clients after {timeout_s} s")
            time.sleep(0.01)

    # -- protocol ---------------------------------------------------------------------------------------------
    async def _handle(self, ws) -> None:
        self._clients.add(ws)
        self.connections += 1
        ws.subscriptions = {}
        ws.advertised = {}
        try:
            async for raw in ws:
                try:
                    message = json.loads(raw)
                except json.JSONDecodeError as exc:
                    await self._status(ws, f"invalid JSON: {exc}")
                    continue
                self.received.append(message)
                await self._dispatch(ws, message)
        except Exception:  # noqa: BLE001 - an aborted connection ends the handler
            pass
        finally:
            self._clients.discard(ws)

    async def _status(self, ws, text: str) -> None:
        self.errors.append(text)
        await ws.send(json.dumps({"op": "status", "level": "error", "msg": text}))

    def _relative(self, topic: str) -> str | None:
        return topic[len(self.ns) + 1:] if topic.startswith(self.ns + "/") else None

    async def _dispatch(self, ws, m: dict) -> None:
        op = m.get("op")
        topic = m.get("topic", "")
        if op == "subscribe":
            expected = self.STATE_TYPES.get(self._relative(topic))
            if expected is None:
                return await self._status(ws, f"subscribe: unknown topic {topic}")
            if m.get("type") not in (None, expected):
                return await self._status(ws, f"subscribe: {topic} is {expected}, not {m.get('type')}")
            ws.subscriptions[topic] = m.get("id")
        elif op == "unsubscribe":
            ws.subscriptions.pop(topic, None)
        elif op == "advertise":
            expected = self.COMMAND_TYPES.get(self._relative(topic))
            if expected is None or m.get("type") != expected:
                return await self._status(ws, f"advertise: {topic} with type {m.get('type')} is not a command "
                                              f"topic of {self.STACK}")
            ws.advertised[topic] = m.get("type")
        elif op == "unadvertise":
            ws.advertised.pop(topic, None)
        elif op == "publish":
            if topic not in ws.advertised:
                return await self._status(ws, f"publish on {topic} without advertise")
            self._command(topic, m.get("msg"))
        elif op == "call_service":
            asyncio.ensure_future(self._service(ws, m))
        else:
            await self._status(ws, f"unsupported op {op!r}")

    async def _service(self, ws, m: dict) -> None:
        service = m.get("service", "")
        self.service_requests.append(m)
        if self.service_delay_s:
            await asyncio.sleep(self.service_delay_s)
        values = self._answer(service, m.get("args") or {})
        if values is None:  # rosbridge answers an unknown service with result false and a string
            return await self._send(ws, {"op": "service_response", "id": m.get("id"), "service": service,
                                         "values": f"Service {service} does not exist", "result": False})
        await self._send(ws, {"op": "service_response", "id": m.get("id"), "service": service,
                              "values": values, "result": True})

    async def _send(self, ws, message: dict) -> None:
        try:
            await ws.send(json.dumps(message))
        except Exception:  # noqa: BLE001 - the client went away
            pass

    # -- the robot ---------------------------------------------------------------------------------------------
    async def _tick(self) -> None:
        # The robot moves by the time that really passed, as a real controller does whatever the host's load: on a
        # busy machine the loop's sleeps run long, and a fixed step would slow the robot behind its commands.
        last = time.monotonic()
        while True:
            await asyncio.sleep(1.0 / self.rate_hz)
            now = time.monotonic()
            extra = self._integrate(max(now - last, 1e-6))
            last = now
            if not self.publishing:
                continue
            messages = self._state_messages(extra)
            for ws in list(self._clients):
                for relative, msg in messages.items():
                    topic = self.topic(relative)
                    if topic in ws.subscriptions:
                        await self._send(ws, {"op": "publish", "topic": topic, "msg": msg})

    # -- what a robot fake fills in -------------------------------------------------------------------------------
    def _command(self, topic: str, msg) -> None:
        raise NotImplementedError

    def _answer(self, service: str, args: dict):
        """The service's answer values, or None for a service that does not exist."""
        raise NotImplementedError

    def _integrate(self, dt: float):
        raise NotImplementedError

    def _state_messages(self, extra) -> dict:
        raise NotImplementedError
