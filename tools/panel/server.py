"""The panel's web server: the page, its assets, and a websocket between the page and the loop.

A Starlette app served by uvicorn. ``/`` is the page, ``/static/`` its script, style and the
plotting library (uPlot, shipped in the package: the panel needs no network), ``/ws`` the
websocket. Everything on the websocket is JSON text.

From the server: ``config`` once (the sample's fields, the DBC's fault kinds with their value
ranges, the target range, the DTCs), then ``update`` every ``UPDATE_INTERVAL_S``: the samples
taken since the last update and the loop's status (``reset`` when the loop started over); and one
``ok`` or ``error`` for each request, with the request's ``id`` if it had one.

From the page, requests (``REQUESTS``: each type and the keys it takes)::

    {"type": "set_target", "angle_rad": 0.8}
    {"type": "inject_fault", "kind": "ActuatorVoltage", "value": 1.2, "duration_s": 5}
    {"type": "remove_fault", "kind": "ActuatorVoltage"}     {"type": "clear_faults"}
    {"type": "clear_dtc"}   {"type": "pause"}   {"type": "resume"}   {"type": "step"}
    {"type": "speed", "speed": 2}   {"type": "record"}   {"type": "stop"}

A request that is not JSON, not an object, of an unknown type, with a key it does not take or a
value out of range is refused with an ``error`` naming what was wrong; the connection and the loop
go on. The folder a recording goes to is the server's choice (``runs/<time>-panel``), never the
page's. More than ``max_clients`` pages at once: the one too many is told so and closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
import threading
from collections.abc import AsyncIterator, Callable
from datetime import datetime
from pathlib import Path
from typing import Any

import uvicorn
from etv_hil.tools.panel.loop import (
    DTC_SIGNALS,
    SAMPLE_FIELDS,
    SAMPLE_PERIOD_S,
    SPEED_RANGE,
    TARGET_RANGE_RAD,
    PanelLoop,
    PanelRequestError,
)
from starlette.applications import Starlette
from starlette.responses import FileResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

STATIC_DIR = Path(__file__).with_name("static")
UPDATE_INTERVAL_S = 0.05
"""How often a page gets the new samples (20 updates a second; the page draws at its own rate)."""
MAX_MESSAGE_BYTES = 4096
DEFAULT_MAX_CLIENTS = 8
REQUESTS: dict[str, tuple[str, ...]] = {
    "set_target": ("angle_rad",),
    "inject_fault": ("kind", "value", "duration_s"),
    "remove_fault": ("kind",),
    "clear_faults": (),
    "clear_dtc": (),
    "pause": (),
    "resume": (),
    "step": (),
    "speed": ("speed",),
    "record": (),
    "stop": (),
}
"""Each request type and the keys it may carry besides ``type`` and ``id``."""
REQUIRED = {
    "set_target": ("angle_rad",),
    "inject_fault": ("kind",),
    "remove_fault": ("kind",),
    "speed": ("speed",),
}


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")


def parse_request(text: str | bytes | None) -> dict[str, Any]:
    """A page's request, checked for shape (the loop checks the values): ``PanelRequestError``."""
    if not isinstance(text, str):
        raise PanelRequestError("expected a JSON text message, got a binary one")
    if len(text.encode()) > MAX_MESSAGE_BYTES:
        raise PanelRequestError(f"message of {len(text.encode())} bytes: at most {MAX_MESSAGE_BYTES}")
    try:
        request = json.loads(text, parse_constant=_refuse_constant)
    except ValueError as exc:
        raise PanelRequestError(f"not JSON: {exc}") from None
    if not isinstance(request, dict):
        raise PanelRequestError(f"expected a JSON object with a type, got {type(request).__name__}")
    kind = request.get("type")
    if kind not in REQUESTS:
        raise PanelRequestError(f"type {kind!r}: expected one of {', '.join(REQUESTS)}")
    unknown = sorted(set(request) - {"type", "id", *REQUESTS[kind]})
    if unknown:
        takes = ", ".join(REQUESTS[kind]) or "nothing"
        raise PanelRequestError(f"{kind}: unknown key {unknown[0]!r} (it takes {takes})")
    missing = [key for key in REQUIRED.get(kind, ()) if key not in request]
    if missing:
        raise PanelRequestError(f"{kind}: missing {missing[0]!r}")
    if "id" in request and not (isinstance(request["id"], int | str) and len(str(request["id"])) <= 64):
        raise PanelRequestError("id: expected a number or a short string")
    return request


class PanelServer:
    """The app around one ``PanelLoop``; recordings go under ``runs_dir``."""

    def __init__(
        self,
        panel: PanelLoop,
        runs_dir: Path,
        max_clients: int = DEFAULT_MAX_CLIENTS,
        on_ready: Callable[[], None] | None = None,
    ) -> None:
        self.panel = panel
        self.runs_dir = runs_dir
        self.max_clients = max_clients
        self.clients = 0
        self.refused = 0
        self._on_ready = on_ready
        self.app = Starlette(
            routes=[
                Route("/", self._page),
                Route("/favicon.ico", lambda _request: Response(status_code=204)),
                Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
                WebSocketRoute("/ws", self._websocket),
            ],
            lifespan=self._lifespan,
        )

    @contextlib.asynccontextmanager
    async def _lifespan(self, _app: Starlette) -> AsyncIterator[None]:
        if self._on_ready is not None:
            self._on_ready()
        yield

    async def _page(self, _request: object) -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html")

    def config(self) -> dict[str, Any]:
        return {
            "type": "config",
            "fields": list(SAMPLE_FIELDS),
            "sample_period_s": SAMPLE_PERIOD_S,
            "target_range_rad": list(TARGET_RANGE_RAD),
            "speed_range": list(SPEED_RANGE),
            "fault_kinds": {
                kind: {"min": low, "max": high, "unit": unit}
                for kind, (low, high, unit) in self.panel.fault_kinds.items()
            },
            "dtcs": [name.removeprefix("DTC_") for name in DTC_SIGNALS],
            "controller": self.panel.controller,
            "arith": self.panel.arith,
            "attached_to": self.panel.attached_to,
            "scenario": self.panel.scenario.name,
        }

    async def _websocket(self, websocket: WebSocket) -> None:
        await websocket.accept()
        if self.clients >= self.max_clients:
            self.refused += 1
            message = f"the panel serves {self.max_clients} pages at once; close one and reload"
            await websocket.send_json({"type": "error", "message": message})
            await websocket.close(code=1013, reason="too many clients")
            return
        self.clients += 1
        sender = asyncio.create_task(self._send_updates(websocket))
        try:
            await websocket.send_json(self.config())
            while True:
                received = await websocket.receive()
                if received["type"] == "websocket.disconnect":
                    return
                await self._answer(websocket, received.get("text", received.get("bytes")))
        except WebSocketDisconnect:
            return
        finally:
            self.clients -= 1
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sender

    async def _answer(self, websocket: WebSocket, text: str | bytes | None) -> None:
        request: dict[str, Any] = {}
        try:
            request = parse_request(text)
            result = await asyncio.wrap_future(self._carry_out(request))
        except PanelRequestError as exc:
            reply: dict[str, Any] = {"type": "error", "message": str(exc)}
        except Exception as exc:  # a fault of the panel's own: the page hears of it, the socket goes on
            reply = {
                "type": "error",
                "message": f"{request.get('type')}: failed: {type(exc).__name__}: {exc}",
            }
        else:
            reply = {"type": "ok", "request": request["type"], "result": result}
        if "id" in request:
            reply["id"] = request["id"]
        await websocket.send_text(json.dumps(reply, default=str))

    def _carry_out(self, request: dict[str, Any]) -> Any:
        panel, kind = self.panel, request["type"]
        if kind == "set_target":
            return panel.set_target(request["angle_rad"])
        if kind == "inject_fault":
            return panel.inject_fault(request["kind"], request.get("value", 0.0), request.get("duration_s"))
        if kind == "remove_fault":
            return panel.remove_fault(request["kind"])
        if kind == "speed":
            return panel.set_speed(request["speed"])
        if kind == "record":
            return panel.start_recording(self.runs_dir / f"{datetime.now():%Y%m%d-%H%M%S-%f}-panel")
        actions = {
            "clear_faults": panel.clear_faults,
            "clear_dtc": panel.clear_dtc,
            "pause": panel.pause,
            "resume": panel.resume,
            "step": panel.single_step,
            "stop": panel.stop_recording,
        }
        return actions[kind]()

    async def _send_updates(self, websocket: WebSocket) -> None:
        sequence, epoch = 0, None
        while True:
            status = self.panel.status()
            reset = status["epoch"] != epoch
            if reset:
                epoch, sequence = status["epoch"], 0
            sequence, samples = self.panel.samples_since(sequence)
            update = {
                "type": "update",
                "reset": reset,
                "samples": [[_finite(value) for value in sample] for sample in samples],
                "status": status | {"clients": self.clients},
            }
            await websocket.send_text(json.dumps(update, default=str))
            await asyncio.sleep(UPDATE_INTERVAL_S)


def listening_socket(host: str, port: int) -> socket.socket:
    """The server's socket, bound and listening before the server starts: its port is known (0
    picks a free one) and a page that connects early waits instead of being refused."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    sock.listen(64)
    return sock


def uvicorn_server(app: Starlette) -> uvicorn.Server:
    config = uvicorn.Config(app, log_level="warning", ws="websockets-sansio", lifespan="on", access_log=False)
    return uvicorn.Server(config)


class BackgroundServer:
    """A ``PanelServer`` served in a thread of this process (tests); ``url`` once started."""

    def __init__(self, server: PanelServer, host: str = "127.0.0.1", port: int = 0) -> None:
        self._socket = listening_socket(host, port)
        bound_host, bound_port = self._socket.getsockname()[:2]
        self.url = f"http://{bound_host}:{bound_port}/"
        self._server = uvicorn_server(server.app)
        self._thread = threading.Thread(
            target=self._server.run, kwargs={"sockets": [self._socket]}, daemon=True
        )

    def __enter__(self) -> BackgroundServer:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._server.should_exit = True
        self._thread.join(10)
        self._socket.close()
