"""The RWS 1.0 subset (IRC5, RobotWare 6) that abb-robot-client 0.4.0 uses, as a threaded HTTP/1.1 server.

Listens on the emulator's address only. Every request needs `json=1` in its query (the client always sends
it; RWS 1.0 answers XHTML without it, this emulator a JSON error instead). Bodies are JSON with
Content-Type exactly `application/json`: the client compares the header with `==`, so a `; charset=utf-8`
makes it skip the body and fail. Successful actions answer 204 with no body (the client returns None
before it looks at the content type). POST parameters are form-encoded, as the client sends them.

Authentication is HTTP digest (realm "validusers@robapi.abb", qop auth, MD5), user "Default User" with
password "robotics" unless configured. A request without valid credentials gets 401 with the challenge;
`requests`' HTTPDigestAuth answers it once and then sends the header unasked with every request, nonce count
increasing. A successful login also sets the session cookies `-http-session-` and `ABBCX` (the client's
`subscribe()` reads ABBCX); a valid session cookie alone is accepted too. `GET /logout` ends that session.
Only 401 responses carry `WWW-Authenticate`: the client retries digest on *any* 4xx that does.

Resources:
  GET  /rw/rapid/tasks                                  _embedded._state[]: T_ROB1 (rap-task-li)
  POST /rw/rapid/tasks/T_ROB1?action=activate           204 (the only task, always active)
  POST /rw/rapid/execution?action=start|stop|resetpp     204; start: form cycle=asis|once|forever
  GET  /rw/rapid/execution                              _state[0] {ctrlexecstate running|stopped, cycle}
  GET  /rw/iosystem/signals/[Local/DRV_1/]<name>        _state[0] {name, type, lvalue "0"|"1", …}
  POST /rw/iosystem/signals/[Local/DRV_1/]<name>?action=set   form lvalue=0|1 → 204
  GET  /rw/motionsystem/mechunits/ROB_1/jointtarget     _state[0] ms-jointtarget {rax_1…rax_6 deg, eax_a…f}
  GET  /rw/panel/ctrlstate                              _state[0] {ctrlstate motoron|motoroff}
  POST /rw/panel/ctrlstate?action=setctrlstate          form ctrl-state=motoron|motoroff → 204
  GET  /rw/panel/opmode                                 _state[0] {opmode AUTO}
  GET  /rw/system                                       _state[0] {rwversion, rwversionname, name, …}
  GET  /logout                                          204
The emulator's own, only when its plant knows the truth (a `TruthPlant`: the MuJoCo delta; otherwise 404, as
a real IRC5 answers), same authentication, for `drivers.delta.emulator_truth`:
  GET  /throwctl/status                                 _state[0] throwctl-status {t, holding, t_command,
                                                        release_at, released_t, throw, next_throw, landing
                                                        {t, point, surface, velocity} | null, projectile
                                                        {position, orientation_wxyz}, target {position,
                                                        normal, radius, sticky}} (the newest cycle's)
  POST /throwctl/target                                 form position=x,y,z normal=nx,ny,nz radius=r
                                                        sticky=true|false → 204 once the cycle placed it
  POST /throwctl/throw                                  form index=N → 204 once the cycle took it: the next
                                                        release is throw N (its jitter drawn from (seed, N))
  POST /throwctl/subscribe                              form host=IPv4 port=N → 204: that status every 20 ms as
                                                        a UDP datagram to host:port (truth_stream.py)
  POST /throwctl/unsubscribe                            form host=IPv4 port=N → 204: no more datagrams to it
Anything else: `{"_embedded": {"_type": "status", "status": {"code": N, "msg": …}}}` with HTTP 400 (bad
parameters, refused), 404 (no such resource), 405 (wrong method) or 411 (a chunked body); N is the HTTP status (a real
controller's codes are large negative numbers: match the HTTP status or the message, never N).
"""
from __future__ import annotations

import ipaddress
import hashlib
import json
import math
import secrets
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, unquote, urlsplit
from urllib.request import parse_http_list, parse_keqv_list

from drivers.delta.emulator.controller import ROBAX, ControllerError

__all__ = ["RwsServer", "REALM", "DEFAULT_USERS", "RW_VERSION", "CONTENT_TYPE"]

REALM = "validusers@robapi.abb"
DEFAULT_USERS = {"Default User": "robotics"}
RW_VERSION = "6.15.00.00"               # what /rw/system reports (RWS 1.0 is RobotWare 6)
CONTENT_TYPE = "application/json"
MECHUNIT = "ROB_1"
NETWORK, UNIT = "Local", "DRV_1"
UNUSED_AXIS = "9E+09"                   # RAPID's value for an axis that is not there
MAX_NONCES = 256
MAX_BODY = 1 << 16
IDLE_TIMEOUT_S = 60.0


def _md5(text: str) -> str:
    return hashlib.md5(text.encode("utf-8"), usedforsecurity=False).hexdigest()


class _HttpServer(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, addr, handler, rws: "RwsServer"):
        self.rws = rws
        self.conns: set = set()
        self.conns_lock = threading.Lock()
        super().__init__(addr, handler)

    def process_request(self, request, client_address):
        with self.conns_lock:
            self.conns.add(request)
        super().process_request(request, client_address)

    def shutdown_request(self, request):
        with self.conns_lock:
            self.conns.discard(request)
        super().shutdown_request(request)


class RwsServer:
    def __init__(self, controller, host: str, port: int, users: dict | None = None, log=None,
                 truth_stream=None):
        self.controller = controller
        self.truth_stream = truth_stream
        self.host = host
        self.port = int(port)
        self.users = dict(users or DEFAULT_USERS)
        self.log = log or controller.log
        self.requests = 0
        self.dropped = False
        self._nonces: dict[str, None] = {}          # insertion-ordered: the oldest is forgotten first
        self._sessions: set[str] = set()
        self._lock = threading.Lock()
        self._httpd: _HttpServer | None = None
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self._httpd = _HttpServer((self.host, self.port), _Handler, self)
        self.port = self._httpd.server_address[1]
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="rws", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        httpd, self._httpd = self._httpd, None
        if httpd is None:
            return
        httpd.shutdown()
        httpd.server_close()
        with httpd.conns_lock:
            conns = list(httpd.conns)
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            try:
                c.close()
            except OSError:
                pass

    def drop(self) -> None:
        """Fault: stop listening and close every connection (call from any thread but the server's)."""
        if not self.dropped:
            self.dropped = True
            self.stop()
            self.log("RWS dropped: not listening, every connection closed")

    # ------------------------------------------------------------------ auth
    def new_nonce(self) -> str:
        n = secrets.token_hex(16)
        with self._lock:
            self._nonces[n] = None
            while len(self._nonces) > MAX_NONCES:
                self._nonces.pop(next(iter(self._nonces)))
        return n

    def check_digest(self, header: str, method: str, uri: str) -> bool:
        if not header[:7].lower() == "digest ":
            return False
        try:
            f = parse_keqv_list(parse_http_list(header[7:]))
        except ValueError:
            return False
        user = f.get("username")
        with self._lock:
            known_nonce = f.get("nonce") in self._nonces
        if user not in self.users or f.get("realm") != REALM or not known_nonce or f.get("uri") != uri:
            return False
        if f.get("algorithm", "MD5").upper() != "MD5":
            return False
        ha1 = _md5(f"{user}:{REALM}:{self.users[user]}")
        ha2 = _md5(f"{method}:{uri}")
        qop = f.get("qop")
        if qop is None:
            expected = _md5(f"{ha1}:{f['nonce']}:{ha2}")
        elif qop == "auth" and "nc" in f and "cnonce" in f:
            expected = _md5(f"{ha1}:{f['nonce']}:{f['nc']}:{f['cnonce']}:auth:{ha2}")
        else:
            return False
        return secrets.compare_digest(expected, f.get("response", ""))

    def new_session(self) -> str:
        sid = secrets.token_hex(12)
        with self._lock:
            self._sessions.add(sid)
        return sid

    def has_session(self, sid: str | None) -> bool:
        with self._lock:
            return sid is not None and sid in self._sessions

    def end_session(self, sid: str | None) -> None:
        with self._lock:
            self._sessions.discard(sid)


def _state(typ: str, title: str, **fields) -> dict:
    return {"_type": typ, "_title": title, **fields}


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    disable_nagle_algorithm = True     # headers and body are two writes: with Nagle + delayed ACK, 40 ms each
    server_version = "RWS-emulator/1.0"
    sys_version = ""
    timeout = IDLE_TIMEOUT_S
    _cookie_headers: dict = {}         # the session cookies a response sets (per request, set in _handle)

    def log_message(self, format, *args):      # (quiet: a controller does not print every request)
        pass

    # ------------------------------------------------------------------ plumbing
    def do_GET(self):
        self._handle("GET")

    def do_POST(self):
        self._handle("POST")

    def do_PUT(self):
        self._handle("PUT")

    def do_DELETE(self):
        self._handle("DELETE")

    def _cookies(self) -> dict:
        out = {}
        for part in (self.headers.get("Cookie") or "").split(";"):
            if "=" in part:
                k, v = part.split("=", 1)
                out[k.strip()] = v.strip()
        return out

    def _send(self, status: int, body: dict | None = None, headers: dict | None = None) -> None:
        data = b"" if body is None else json.dumps(body, separators=(",", ":")).encode()
        self.send_response(status)
        if status < 400:
            headers = {**self._cookie_headers, **(headers or {})}
        for k, v in (headers or {}).items():
            if isinstance(v, list):
                for x in v:
                    self.send_header(k, x)
            else:
                self.send_header(k, v)
        if body is not None:
            self.send_header("Content-Type", CONTENT_TYPE)
        self.send_header("Content-Length", str(len(data)))
        self._headers_buffer.append(b"\r\n" + data)    # end_headers' blank line and the body: one segment
        self.flush_headers()

    def _error(self, status: int, msg: str, headers: dict | None = None) -> None:
        self._send(status, {"_links": {"base": {"href": self._base()}},
                            "_embedded": {"_type": "status", "status": {"code": status, "msg": msg}}}, headers)

    def _base(self) -> str:
        rws = self.server.rws
        return f"http://{rws.host}:{rws.port}/"

    def _ok(self, typ: str, title: str, **fields) -> None:
        self._state_list([_state(typ, title, **fields)])

    def _state_list(self, states: list) -> None:
        self._send(200, {"_links": {"base": {"href": self._base()}}, "_embedded": {"_state": states}})

    def _handle(self, method: str) -> None:
        rws: RwsServer = self.server.rws
        rws.requests += 1
        self._cookie_headers: dict = {}
        if self.headers.get("Transfer-Encoding"):      # (no client of RWS sends chunked bodies)
            self.close_connection = True
            self._error(411, "send a Content-Length, not a chunked body")
            return
        length = self.headers.get("Content-Length")
        try:
            n = int(length) if length else 0
        except ValueError:
            n = -1
        if not 0 <= n <= MAX_BODY:
            self.close_connection = True
            self._error(400, "bad Content-Length")
            return
        body = self.rfile.read(n) if n else b""          # always read it: the connection is kept alive
        # --- authentication
        cookies = self._cookies()
        sid = cookies.get("-http-session-")
        auth = self.headers.get("Authorization")
        if auth is not None and rws.check_digest(auth, method, self.path):
            if not rws.has_session(sid):
                sid = rws.new_session()
                self._cookie_headers = {"Set-Cookie": [f"-http-session-={sid}; Path=/; HttpOnly",
                                                       f"ABBCX={secrets.randbelow(10**6)}; Path=/"]}
        elif not rws.has_session(sid):
            challenge = (f'Digest realm="{REALM}", qop="auth", nonce="{rws.new_nonce()}", '
                         f'opaque="{secrets.token_hex(8)}", algorithm=MD5')
            self._error(401, "Unauthorized", {"WWW-Authenticate": challenge})
            return
        # --- routing
        url = urlsplit(self.path)
        query = {k: v[-1] for k, v in parse_qs(url.query, keep_blank_values=True).items()}
        if query.get("json") != "1":
            self._error(400, "this emulator answers JSON only: add json=1 to the query")
            return
        try:
            form = {k: v[-1] for k, v in parse_qs(body.decode("utf-8"), keep_blank_values=True).items()}
        except UnicodeDecodeError:
            self._error(400, "the body is not form-encoded UTF-8")
            return
        parts = [unquote(p) for p in url.path.split("/") if p]
        try:
            self._route(method, parts, query.get("action"), form, sid)
        except ControllerError as e:
            self._error(e.status, e.message)
        except Exception as e:               # an emulator bug must not take the server down: say so
            self.server.rws.log(f"RWS {method} {self.path} failed: {type(e).__name__}: {e}")
            self._error(500, f"emulator error: {type(e).__name__}: {e}")

    # ------------------------------------------------------------------ resources
    def _route(self, method: str, parts: list, action: str | None, form: dict, sid: str | None) -> None:
        c = self.server.rws.controller
        p = tuple(parts)

        def need(m):
            if method != m:
                raise ControllerError(405, f"{method} not allowed on /{'/'.join(parts)}")

        if p == ("logout",):
            need("GET")
            self.server.rws.end_session(sid)
            self._send(204, headers={"Set-Cookie": "-http-session-=; Path=/; Max-Age=0"})
            return
        if p[:1] == ("throwctl",) and c.truth is not None:
            self._truth(method, p, form)
            return
        if len(p) < 2 or p[0] != "rw":
            raise ControllerError(404, f"resource /{'/'.join(parts)} not found")
        if p == ("rw", "rapid", "tasks"):
            need("GET")
            self._state_list([_state("rap-task-li", t["name"], **t) for t in c.tasks()])
        elif p[:3] == ("rw", "rapid", "tasks") and len(p) == 4:
            need("POST")
            if p[3] != "T_ROB1":
                raise ControllerError(400, f"task {p[3]} not found")
            if action == "activate":
                self._send(204)
            elif action == "deactivate":
                raise ControllerError(400, "T_ROB1 is the only motion task; it cannot be deactivated")
            else:
                raise ControllerError(400, f"unknown action {action!r} on a task")
        elif p == ("rw", "rapid", "execution"):
            if method == "GET" and action is None:
                state, cycle = c.execution()
                self._ok("rap-execution", "execution", ctrlexecstate=state, cycle=cycle)
                return
            need("POST")
            if action == "start":
                c.rapid_start(form.get("cycle", "asis"))
            elif action == "stop":
                c.rapid_stop("stopped through RWS")
            elif action == "resetpp":
                c.resetpp()
            else:
                raise ControllerError(400, f"unknown action {action!r} on rapid/execution")
            self._send(204)
        elif p[:3] == ("rw", "iosystem", "signals") and len(p) in (4, 6):
            if len(p) == 6 and p[3:5] != (NETWORK, UNIT):
                raise ControllerError(400, f"Signal {'/'.join(p[3:])} not found")
            name = p[-1]
            if method == "GET" and action is None:
                typ, value = c.signal(name)
                self._ok("ios-signal", f"{NETWORK}/{UNIT}/{name}", name=name, type=typ, category="",
                         lvalue=str(value), lstate="not simulated", unitnm=UNIT)
                return
            need("POST")
            if action != "set":
                raise ControllerError(400, f"unknown action {action!r} on a signal")
            lvalue = form.get("lvalue")
            if lvalue not in ("0", "1"):
                raise ControllerError(400, f"lvalue must be 0 or 1 for a digital signal, got {lvalue!r}")
            c.set_signal(name, int(lvalue))
            self._send(204)
        elif p[:3] == ("rw", "motionsystem", "mechunits") and len(p) == 5 and p[4] == "jointtarget":
            need("GET")
            if p[3] != MECHUNIT:
                raise ControllerError(400, f"mechanical unit {p[3]} not found")
            q = c.latest.q
            rax = {f"rax_{i + 1}": (f"{math.degrees(q[i]):.6f}" if i < len(q) else "0") for i in range(ROBAX)}
            eax = {f"eax_{x}": UNUSED_AXIS for x in "abcdef"}
            self._ok("ms-jointtarget", MECHUNIT, **rax, **eax)
        elif p == ("rw", "panel", "ctrlstate"):
            if method == "GET" and action is None:
                self._ok("pnl-ctrlstate", "ctrlstate", ctrlstate=c.ctrlstate())
                return
            need("POST")
            if action != "setctrlstate":
                raise ControllerError(400, f"unknown action {action!r} on panel/ctrlstate")
            want = form.get("ctrl-state")
            if want not in ("motoron", "motoroff"):
                raise ControllerError(400, f"ctrl-state must be motoron or motoroff, got {want!r}")
            c.set_motors(want == "motoron")
            self._send(204)
        elif p == ("rw", "panel", "opmode"):
            need("GET")
            self._ok("pnl-opmode", "opmode", opmode="AUTO")
        elif p == ("rw", "system"):
            need("GET")
            self._ok("sys-system", "system", name="throwctl-delta-emulator", rwversion=RW_VERSION,
                     rwversionname=RW_VERSION.rsplit(".", 1)[0], sysid="{EMULATOR}")
        else:
            raise ControllerError(404, f"resource /{'/'.join(parts)} not found")

    def _truth(self, method: str, p: tuple, form: dict) -> None:
        """The emulator's private truth routes (see the module doc); the plant's changes go through the cycle."""
        c = self.server.rws.controller
        truth = c.truth
        if p == ("throwctl", "status"):
            if method != "GET":
                raise ControllerError(405, f"{method} not allowed on /throwctl/status")
            self._ok("throwctl-status", "status", **truth.truth_status())
        elif p == ("throwctl", "target"):
            if method != "POST":
                raise ControllerError(405, f"{method} not allowed on /throwctl/target")
            position, normal = _vector(form, "position"), _vector(form, "normal")
            if sum(x * x for x in normal) < 1e-18:
                raise ControllerError(400, "normal must not be zero")
            try:
                radius = float(form.get("radius", ""))
            except ValueError:
                raise ControllerError(400, f"radius must be a number, got {form.get('radius')!r}") from None
            if not (math.isfinite(radius) and radius > 0):
                raise ControllerError(400, f"radius must be a positive length in m, got {radius}")
            sticky = form.get("sticky")
            if sticky not in ("true", "false"):
                raise ControllerError(400, f"sticky must be true or false, got {sticky!r}")
            c.apply(lambda: truth.set_target(position, normal, radius, sticky == "true"))
            self._send(204)
        elif p == ("throwctl", "throw"):
            if method != "POST":
                raise ControllerError(405, f"{method} not allowed on /throwctl/throw")
            try:
                index = int(form.get("index", ""))
            except ValueError:
                raise ControllerError(400, f"index must be an integer, got {form.get('index')!r}") from None
            c.apply(lambda: truth.begin_throw(index))
            self._send(204)
        elif p in (("throwctl", "subscribe"), ("throwctl", "unsubscribe")):
            if method != "POST":
                raise ControllerError(405, f"{method} not allowed on /{'/'.join(p)}")
            try:
                host = str(ipaddress.IPv4Address(form.get("host", "")))
            except ValueError:
                raise ControllerError(400, f"host must be an IPv4 address, got {form.get('host')!r}") from None
            try:
                port = int(form.get("port", ""))
            except ValueError:
                port = 0
            if not 1 <= port <= 65535:
                raise ControllerError(400, f"port must be a UDP port 1-65535, got {form.get('port')!r}")
            stream = self.server.rws.truth_stream
            (stream.subscribe if p[1] == "subscribe" else stream.unsubscribe)((host, port))
            self._send(204)
        else:
            raise ControllerError(404, f"resource /{'/'.join(p)} not found")


def _vector(form: dict, key: str) -> list[float]:
    """Three finite numbers, comma-separated (a form field)."""
    text = form.get(key, "")
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise ControllerError(400, f"{key} must be three comma-separated numbers x,y,z, got {text!r}")
    return v
