"""The labelling page's server: sessions of queries, clips rendered ahead, answers checked and stored.

One process serves one :class:`~pipeline.labelling.answers.AnswerLog`. A session is a
single-task :class:`~pipeline.preferences.QueryTable` with a renderer of its segments; the
page always shows the first unanswered query of the first session that has one, so a
restarted server resumes where the person stopped. One worker thread renders clips (the
MuJoCo GL contexts stay on it), ``render_ahead`` queries ahead of the person; a clip asked
for before it is ready waits for it. Stopping the server stops a render at its next frame.

Only the page of this run may answer: a request is refused (403) unless its ``Host`` is the
served address and port (``localhost:<port>`` too on loopback) and its ``Origin``, if any, is
that host's, so a web page reaching the port by DNS rebinding is refused; a POST must also
carry this run's random token (``X-Rewardpipe-Token``), which the page reads from
``/api/state``. Every request is answered: a refusal or a failure is a 4xx or 500 with a
one-line reason, never a dropped connection.

Routes (JSON errors are ``{"error": reason}``, and nothing is written on an error)::

    GET  /                    the page (static/index.html)
    GET  /static/<file>       files of the static folder only (403 for a path outside it)
    GET  /api/state           task, progress, the current query and its clip URLs, the token
    GET  /api/clip?session=S&query_id=Q&side=left|right    a JPEG strip of the clip's frames
    POST /api/answer          {"session": S, "query_id": Q, "label": "left"|"right"|"equal"|"skip"}
"""
from __future__ import annotations

import hmac
import ipaddress
import json
import mimetypes
import queue
import re
import secrets
import threading
from concurrent.futures import CancelledError, Future
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Protocol
from urllib.parse import parse_qs, quote, unquote, urlsplit

import numpy as np

from pipeline.labelling.answers import LABELS, AnswerLog, new_answer
from pipeline.labelling.clips import RenderSettings, encode_strip
from pipeline.preferences import QueryTable

__all__ = ["STATIC_DIR", "TOKEN_HEADER", "SegmentRenderer", "Session", "LabelServer"]

STATIC_DIR = Path(__file__).parent / "static"
MAX_BODY_BYTES = 1024  # an answer is ~60 bytes
TOKEN_HEADER = "X-Rewardpipe-Token"
_SIDES = ("left", "right")


class SegmentRenderer(Protocol):
    """What a session needs to show its queries (:class:`~pipeline.labelling.clips.ReplayRenderer` is one):
    uint8 ``[F, H, W, 3]`` frames of a segment, ``F = settings.num_frames(length)``; once ``stop``
    is set it raises between frames (:func:`~pipeline.labelling.clips.check_stop`)."""

    settings: RenderSettings

    def render_segment(self, episode_index: int, start: int, length: int,
                       stop: threading.Event | None = None) -> np.ndarray: ...


@dataclass
class Session:
    """Queries of one task to label, and how to render their segments (left: segment 0, right: segment 1)."""

    name: str
    table: QueryTable
    renderer: SegmentRenderer
    quality: int = 85

    def __post_init__(self):
        if len(self.table.tasks) != 1:
            raise ValueError(f"a session holds one task's queries; this table holds {', '.join(self.table.tasks)} "
                             f"(label each task's part, QueryTable.for_task)")
        if not self.name or len(self.name) > 100:
            raise ValueError(f"session name must be 1 to 100 characters, got {self.name!r}")
        self.rows = {int(query_id): row for row, query_id in enumerate(self.table.rows["query_id"].tolist())}

    @property
    def task(self) -> str:
        return self.table.tasks[0]

    def render(self, query_id: int, stop: threading.Event | None = None) -> tuple[bytes, bytes]:
        query = self.table.rows[self.rows[query_id]]
        return tuple(
            encode_strip(self.renderer.render_segment(int(query["episode_index"][side]), int(query["start"][side]),
                                                      self.table.segment_length, stop), self.quality)
            for side in range(2)
        )


class RequestError(Exception):
    """A request refused with an HTTP status and a reason."""

    def __init__(self, status: int, reason: str):
        super().__init__(reason)
        self.status, self.reason = status, reason


class LabelServer:
    """Serves sessions on ``host:port`` (``port=0``: a free one) and appends answers to ``log``."""

    def __init__(self, log: AnswerLog, host: str = "127.0.0.1", port: int = 8765, fps: float = 10.0,
                 render_ahead: int = 3, static_dir: Path = STATIC_DIR):
        self.log, self.fps, self.render_ahead, self.static_dir = log, fps, render_ahead, Path(static_dir).resolve()
        self.sessions: dict[str, Session] = {}
        self.changed = threading.Condition()
        self._clips: dict[tuple[str, int], Future] = {}
        self._queue: queue.Queue = queue.Queue()
        self._stopping = threading.Event()
        try:
            self._httpd = ThreadingHTTPServer((host, port), _Handler)
        except OSError as error:  # a busy port or an address this machine does not have: one line, before any work
            raise ValueError(f"cannot serve the labelling page on {host}:{port}: {error.strerror}; "
                             "choose another port (0: any free port)") from None
        self._httpd.daemon_threads = True
        self._httpd.app = self
        self.token = secrets.token_urlsafe(32)
        host, port = self._httpd.server_address[:2]
        names = [host, "localhost"] if ipaddress.ip_address(host).is_loopback else [host]
        self.hosts = {f"{name}:{port}" for name in names}  # the Host headers a request may carry
        self._threads = [threading.Thread(target=self._render_worker, name="label-render", daemon=True),
                         threading.Thread(target=self._httpd.serve_forever, args=(0.1,), name="label-http", daemon=True)]

    @property
    def url(self) -> str:
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def start(self) -> LabelServer:
        for thread in self._threads:
            thread.start()
        return self

    def stop(self) -> None:
        with self.changed:
            self._stopping.set()  # the render under way stops at its next frame (check_stop)
            for future in self._clips.values():
                future.cancel()  # the queued ones: a request waiting for one is answered (503)
            self._queue.put(None)
        self._httpd.shutdown()
        self._httpd.server_close()
        self._threads[0].join()

    # --- sessions ---
    def publish(self, session: Session) -> None:
        with self.changed:
            if session.name in self.sessions:
                raise ValueError(f"session {session.name!r} is already published")
            self.sessions[session.name] = session
            self._render_ahead()
            self.changed.notify_all()

    def withdraw(self, name: str) -> None:
        with self.changed:
            self.sessions.pop(name, None)
            for key in [key for key in self._clips if key[0] == name]:
                self._clips.pop(key).cancel()  # a queued render of it is dropped
            self.changed.notify_all()

    def pending(self, name: str) -> list[int]:
        """Query ids of session ``name`` not answered yet, in table order."""
        answered = self.log.answers(name)
        return [query_id for query_id in self.sessions[name].rows if query_id not in answered]

    def wait(self, name: str, timeout: float | None = None) -> bool:
        """Block until every query of ``name`` is answered (True) or ``timeout`` seconds pass (False)."""
        with self.changed:
            return self.changed.wait_for(lambda: not self.pending(name), timeout)

    def _current(self) -> tuple[Session, int] | None:
        for session in self.sessions.values():
            pending = self.pending(session.name)
            if pending:
                return session, pending[0]
        return None

    # --- rendering ---
    def _render_ahead(self) -> None:
        """Queue the next ``render_ahead`` unanswered queries' clips; forget those of answered ones."""
        upcoming = [(session.name, query_id) for session in self.sessions.values() for query_id in self.pending(session.name)]
        for key in set(self._clips) - set(upcoming):
            self._clips.pop(key)
        for key in upcoming[: self.render_ahead]:
            self._future(key)

    def _future(self, key: tuple[str, int]) -> Future:
        if key not in self._clips:
            self._clips[key] = Future()
            if self._stopping.is_set():  # asked for while stopping: nothing renders it
                self._clips[key].cancel()
            else:
                self._queue.put((key, self._clips[key], self.sessions[key[0]]))
        return self._clips[key]

    def _render_worker(self) -> None:
        renderers = []
        while (job := self._queue.get()) is not None:
            (_, query_id), future, session = job
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(session.render(query_id, self._stopping))
                except Exception as error:  # shown to the person; the server goes on
                    future.set_exception(error)
            renderers.append(session.renderer)
        for renderer in {id(r): r for r in renderers}.values():
            getattr(renderer, "close", lambda: None)()

    def clip(self, name: str, query_id: int, side: str) -> bytes:
        with self.changed:
            session = self._session(name)
            if query_id not in session.rows:
                raise RequestError(404, f"unknown query id {query_id} in session {name!r}")
            future = self._future((name, query_id))
        try:
            return future.result()[_SIDES.index(side)]
        except CancelledError:
            raise RequestError(503, f"query {query_id} is not rendered: its session was withdrawn or the server "
                                    "is stopping") from None
        except Exception as error:
            raise RequestError(500, f"could not render query {query_id}: {error}") from None

    # --- the page's API ---
    def admit(self, method: str, headers) -> None:
        """Refuse a request naming another host or origin (DNS rebinding), and a POST without this run's token."""
        hosts = [host.lower() for host in headers.get_all("Host", [])]
        if len(hosts) != 1 or hosts[0] not in self.hosts:
            raise RequestError(403, f"Host {', '.join(hosts) or 'missing'} is not {' or '.join(sorted(self.hosts))}: "
                                    f"open the page at {self.url}")
        origin = headers.get("Origin")
        if origin is not None and origin.lower() != f"http://{hosts[0]}":
            raise RequestError(403, f"Origin {origin!r} is not http://{hosts[0]}: only the labelling page may ask")
        token = headers.get(TOKEN_HEADER)
        if method == "POST" and token is None:
            raise RequestError(403, f"a POST needs this run's {TOKEN_HEADER} header (the page sends it)")
        if method == "POST" and not hmac.compare_digest(token.encode(), self.token.encode()):
            raise RequestError(403, f"wrong {TOKEN_HEADER}: the page is of an earlier run of the server; reload it")

    def _session(self, name: str) -> Session:
        if name not in self.sessions:
            raise RequestError(404, f"unknown session {name!r}; open sessions: {', '.join(self.sessions) or 'none'}")
        return self.sessions[name]

    def state(self) -> dict:
        with self.changed:
            sessions = [{"name": s.name, "task": s.task, "total": len(s.rows), "answered": len(s.rows) - len(self.pending(s.name))}
                        for s in self.sessions.values()]
            current = self._current()
            if current is None:
                return {"query": None, "sessions": sessions, "token": self.token}
            session, query_id = current
            self._render_ahead()
            clip = f"/api/clip?session={quote(session.name)}&query_id={query_id}&side="
            frames = session.renderer.settings.num_frames(session.table.segment_length)
            return {
                "task": session.task, "session": session.name, "sessions": sessions, "token": self.token,
                "answered": len(session.rows) - len(self.pending(session.name)), "total": len(session.rows),
                "query": {"query_id": query_id, "frames": frames, "fps": self.fps,
                          "left": clip + "left", "right": clip + "right"},
            }

    def answer(self, body: object) -> dict:
        if not isinstance(body, dict) or set(body) != {"session", "query_id", "label"}:
            keys = sorted(body) if isinstance(body, dict) else type(body).__name__
            raise RequestError(400, f"an answer is a JSON object with exactly session, query_id, label; got {keys}")
        name, query_id, label = body["session"], body["query_id"], body["label"]
        if not isinstance(name, str) or not isinstance(query_id, int) or isinstance(query_id, bool):
            raise RequestError(400, f"session must be a string and query_id an integer, got {name!r} and {query_id!r}")
        if label not in LABELS:
            raise RequestError(400, f"label must be one of {', '.join(LABELS)}, got {label!r}")
        with self.changed:
            session = self._session(name)
            if query_id not in session.rows:
                raise RequestError(404, f"unknown query id {query_id} in session {name!r}")
            if query_id in self.log.answers(name):
                raise RequestError(409, f"query {query_id} of session {name!r} is already answered")
            self.log.append(new_answer(name, session.table, session.rows[query_id], label))
            self.changed.notify_all()
        return self.state()


def _count(text: str) -> int | None:
    """``text`` as a number if it is 1 to 18 ASCII digits, else None (``'²'.isdigit()`` holds, ``int('²')`` fails)."""
    return int(text) if re.fullmatch(r"[0-9]{1,18}", text) else None


class _Handler(BaseHTTPRequestHandler):
    server_version = "rewardpipe-label"
    protocol_version = "HTTP/1.1"

    def log_message(self, format, *args):  # the page polls; a log line per request is noise
        pass

    @property
    def app(self) -> LabelServer:
        return self.server.app

    def _send(self, status: int, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        if self.command == "POST" and status >= 400:
            self.send_header("Connection", "close")  # its body may be unread
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, value: dict) -> None:
        self._send(status, json.dumps(value).encode(), "application/json")

    def _handle(self, route) -> None:
        try:
            self.app.admit(self.command, self.headers)
            route()
        except RequestError as error:
            self._json(error.status, {"error": error.reason})
        except ConnectionError:  # the client left: no one to answer
            self.close_connection = True
        except Exception as error:  # a bug: still an answer, one line, and the server goes on
            self._json(500, {"error": f"internal error: {type(error).__name__}: {error}".splitlines()[0]})

    def do_GET(self):
        self._handle(self._get)

    def do_POST(self):
        self._handle(self._post)

    def _get(self) -> None:
        url = urlsplit(self.path)
        if url.path == "/":
            return self._static("index.html")
        if url.path.startswith("/static/"):
            return self._static(unquote(url.path[len("/static/"):]))
        if url.path == "/api/state":
            return self._json(200, self.app.state())
        if url.path == "/api/clip":
            params = parse_qs(url.query)
            if set(params) != {"session", "query_id", "side"} or any(len(v) != 1 for v in params.values()):
                raise RequestError(400, "a clip is asked for with exactly one session, query_id and side")
            side, query_id = params["side"][0], _count(params["query_id"][0])
            if side not in _SIDES or query_id is None:
                raise RequestError(400, f"side must be left or right and query_id an integer, "
                                        f"got {side!r} and {params['query_id'][0]!r}")
            return self._send(200, self.app.clip(params["session"][0], query_id, side), "image/jpeg")
        raise RequestError(404, f"no route {url.path!r}")

    def _static(self, name: str) -> None:
        root = self.app.static_dir
        if "\0" in name:
            raise RequestError(400, f"a file name holds no NUL byte, got {name!r}")
        path = (root / name).resolve()
        if not path.is_relative_to(root):
            raise RequestError(403, f"{name!r} is outside the static folder")
        try:
            body = path.read_bytes()
        except OSError:  # missing, a folder, a name too long
            raise RequestError(404, f"no static file {name!r}") from None
        self._send(200, body, mimetypes.guess_type(path.name)[0] or "application/octet-stream")

    def _post(self) -> None:
        if urlsplit(self.path).path != "/api/answer":
            raise RequestError(404, f"no route {self.path!r}")
        if self.headers.get_content_type() != "application/json":
            raise RequestError(415, f"an answer is sent as application/json, got {self.headers.get_content_type()}")
        length = self.headers.get("Content-Length")
        if length is None:
            raise RequestError(411, "an answer needs a Content-Length header")
        size = _count(length)
        if size is None:
            raise RequestError(400, f"Content-Length must be a number of bytes, got {length!r}")
        if size > MAX_BODY_BYTES:
            raise RequestError(413, f"an answer is at most {MAX_BODY_BYTES} bytes, got {size}")
        try:
            body = json.loads(self.rfile.read(size).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise RequestError(400, f"the body is not JSON: {error}") from None
        self._json(200, self.app.answer(body))
