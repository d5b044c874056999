"""The local web server of ``perp drive`` (design §12.2): the page, and one WebSocket for
the one car.

Starlette on uvicorn, on a socket the stage has already bound (so that a port in use is a
sentence before anything starts). ``GET /`` is the page (``page.html``, whole: it loads
nothing from anywhere, and its Content-Security-Policy lets it reach nothing but this
server); ``/ws`` is the drive. The first WebSocket takes the wheel: the recording begins, the
session steps in real time and each step's state goes to the page (the newest only, so a
slow page skips frames, never falls behind). The page's keys and its #finish come back the
same way. Any later WebSocket gets one sentence and is closed: one server, one car. A
request whose Host or Origin is not this server's (a page elsewhere trying to reach it
through the person's browser) is refused.

The drive ends on #finish, at its duration or a collision, when the page goes away
("closed") or on Ctrl-C / SIGTERM ("interrupted"); whatever ends it, the rows are published
(``recording.publish``) before the server stops.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import resources
from typing import Any

from perp_cli.drive.recording import PendingDrive
from perp_cli.drive.session import DriveSession

#: What a second browser is told.
ONE_CAR = (
    "This drive already has its driver: perp drive serves one car, so start another "
    "`perp drive --port N` for a second one."
)
_PAGE = "page.html"


def page() -> str:
    """The page's HTML, as the package ships it."""
    return resources.files("perp_cli.drive").joinpath(_PAGE).read_text(encoding="utf-8")


def page_version() -> int:
    """The page's version, from its ``perp-page-version`` meta tag (recorded per drive)."""
    text = page()
    marker = '<meta name="perp-page-version" content="'
    start = text.index(marker) + len(marker)
    return int(text[start : text.index('"', start)])


@dataclass
class Outcome:
    """How a serve ended: the drive published (None if nobody drove), whether a signal
    stopped it, and an error that ended the drive early."""

    artifact: Any = None
    interrupted: bool = False
    error: BaseException | None = None


class DriveServer:
    """The server of one drive; see the module docstring. ``begin()`` starts the recording
    when the person takes the wheel; ``publish(pending, end)`` publishes it."""

    def __init__(
        self,
        session: DriveSession,
        sock: socket.socket,
        hello: dict,
        begin: Callable[[], PendingDrive],
        publish: Callable[[PendingDrive, str], Any],
        allowed_hosts: set[str] | None,
    ) -> None:
        self.session = session
        self.sock = sock
        self.hello = hello
        self.begin = begin
        self.publish = publish
        #: ``host:port`` a request may name; None: any (``--allow-remote``).
        self.allowed_hosts = allowed_hosts
        self.taken = False
        self.outcome = Outcome()
        self._latest: dict | None = None
        self._ready = asyncio.Event()
        self._server: Any = None

    # ----------------------------------------------------------------- the app

    def app(self):
        from starlette.applications import Starlette
        from starlette.responses import HTMLResponse, PlainTextResponse
        from starlette.routing import Route, WebSocketRoute

        async def index(request):
            host = request.headers.get("host", "")
            if not self._host_ok(host):
                return PlainTextResponse(f"{host!r} is not this drive's server.", 403)
            policy = (
                "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; "
                f"img-src data:; connect-src ws://{host}"
            )
            return HTMLResponse(page(), headers={"Content-Security-Policy": policy})

        return Starlette(routes=[Route("/", index), WebSocketRoute("/ws", self._socket)])

    def _host_ok(self, host: str) -> bool:
        return self.allowed_hosts is None or host in self.allowed_hosts

    def _origin_ok(self, websocket) -> bool:
        origin = websocket.headers.get("origin")
        if not self._host_ok(websocket.headers.get("host", "")):
            return False
        return origin is None or origin.removeprefix("http://") in (
            self.allowed_hosts or {websocket.headers.get("host", "")}
        )

    async def _socket(self, websocket) -> None:
        if not self._origin_ok(websocket):
            await websocket.close(code=1008)
            return
        await websocket.accept()
        if self.taken:
            await websocket.send_json({"type": "refused", "message": ONE_CAR})
            await websocket.close(code=1008)
            return
        self.taken = True
        try:
            await self._drive(websocket)
        except Exception as exc:  # the recording could not begin or be published: say it
            self.outcome.error = self.outcome.error or exc
        finally:
            if self._server is not None:
                self._server.should_exit = True

    async def _drive(self, websocket) -> None:
        session = self.session
        pending = self.begin()
        await websocket.send_json(self.hello | {"drive_id": pending.drive_id})
        await websocket.send_json(session.state())
        tasks = [
            asyncio.create_task(self._receive(websocket)),
            asyncio.create_task(self._send(websocket)),
        ]
        writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="perp-drive-writer")
        writes = []

        def flush() -> None:
            writes.append(writer.submit(pending.write_part, *session.take_rows()))

        try:
            await session.drive(self._state, flush)
        except Exception as exc:  # SUMO failing mid-drive: keep what was driven, then say it
            self.outcome.error = exc
            session.stop("failed")
        finally:
            flush()
            for task in tasks:
                task.cancel()
            await asyncio.to_thread(writer.shutdown, True)
            session.close()
        for write in writes:
            write.result()
        artifact = await asyncio.to_thread(self.publish, pending, session.end)
        self.outcome.artifact = artifact
        saved = {"type": "saved", "id": None, "finished": False, "end": session.end, "rows": 0}
        saved["message"] = "Nothing was driven, so no drive was saved."
        if artifact is not None:
            metrics = artifact.manifest.metrics
            state = "finished" if metrics["finished"] else "unfinished"
            saved |= {"id": artifact.id, "finished": metrics["finished"], "rows": metrics["steps"]}
            saved["message"] = (
                f"Saved as {artifact.id} ({state}, {metrics['duration_s']:.1f} s driven)."
            )
        with contextlib.suppress(Exception):  # the page may be gone: the drive is saved anyway
            await websocket.send_json(saved)
            await websocket.close()

    async def _receive(self, websocket) -> None:
        from starlette.websockets import WebSocketDisconnect

        try:
            while True:
                try:
                    message = json.loads(await websocket.receive_text())
                except (ValueError, KeyError):
                    continue  # not a message of the page's: ignored
                if not isinstance(message, dict):
                    continue
                if message.get("type") == "key":
                    self.session.press(str(message.get("key")), bool(message.get("pressed")))
                elif message.get("type") == "finish":
                    self.session.stop("finish")
        except (WebSocketDisconnect, RuntimeError):
            self.session.stop("closed")

    def _state(self, state: dict) -> None:
        self._latest = state
        self._ready.set()

    async def _send(self, websocket) -> None:
        try:
            while True:
                await self._ready.wait()
                self._ready.clear()
                await websocket.send_text(json.dumps(self._latest))
        except asyncio.CancelledError:
            raise
        except Exception:
            self.session.stop("closed")

    # ----------------------------------------------------------------- serving

    def serve(self) -> Outcome:
        """Serve until the drive is published (or a signal stops a server nobody drove)."""
        import uvicorn

        server_ref = self

        class _Server(uvicorn.Server):
            def handle_exit(self, sig, frame) -> None:
                # Ctrl-C or SIGTERM: the drive ends and is published before the server stops.
                server_ref.outcome.interrupted = True
                server_ref.session.stop("interrupted")
                super().handle_exit(sig, frame)

        config = uvicorn.Config(
            self.app(), log_level="warning", access_log=False, lifespan="off", loop="asyncio"
        )
        self._server = _Server(config)
        try:
            self._server.run(sockets=[self.sock])
        except KeyboardInterrupt:  # the signal uvicorn raises again once it has stopped
            self.outcome.interrupted = True
        return self.outcome
