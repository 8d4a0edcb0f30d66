"""An access token for a server other machines can reach.

`stimnav serve --host X` with X not a loopback address shows the MRI and drives a robot for
anyone on that network, so it requires a token: printed at start, asked for by a small page
in the browser, then kept in an HttpOnly cookie. Without it the HTTP server answers only that
page and refuses the websocket handshake (HTTP 403) before any scene data (meshes, MRI
slices) is sent. On loopback no token is asked for (only this machine can connect).

viser (1.1) has no per-client gate before its broadcast stream starts, so the gate sits in
front of viser's own HTTP/websocket handler (`process_request` of the websockets server it
runs): the same hook websockets documents for authentication (e.g. its `basic_auth`).
"""

from __future__ import annotations

import gc
import hmac
import html
import inspect
import ipaddress
import os
import secrets
import stat
from urllib.parse import parse_qs, urlsplit
from websockets.datastructures import Headers
from websockets.http11 import Response
from websockets.asyncio.server import Server

COOKIE = "stimnav_token"


def is_loopback(host: str) -> bool:
    h = (host or "").strip().strip("[]")
    if h in ("localhost", ""):
        return h == "localhost"
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    return secrets.token_urlsafe(18)


TOKEN_ENV = "STIMNAV_TOKEN"
MAX_TOKEN_FILE_BYTES = 4096


def token_from_file(path: str) -> str:
    """The token in a file (its first line, spaces trimmed): kept out of the process list.
    Refused when it is empty, or readable by other users (it would not be a secret)."""

    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"--token-file {path} is not a file; give a file holding the token")
        if st.st_mode & 0o077:
            raise ValueError(f"--token-file {path} may be read by other users (mode {stat.S_IMODE(st.st_mode):o}); chmod 600 it")
        if st.st_size > MAX_TOKEN_FILE_BYTES:
            raise ValueError(f"--token-file {path} is {st.st_size} bytes; a token is one short line")
        with open(path, encoding="utf-8") as f:
            text = f.read(MAX_TOKEN_FILE_BYTES)
    except FileNotFoundError:
        raise ValueError(f"--token-file {path}: no such file; write the token into it (chmod 600)") from None
    except UnicodeDecodeError:
        raise ValueError(f"--token-file {path} is not text; write the token into it as one line") from None
    token = (text.splitlines() or [""])[0].strip()
    if not token:
        raise ValueError(f"--token-file {path} is empty; write the token into it as one line")
    return token


def _cookie_token(request) -> str | None:
    for header in request.headers.get_all("Cookie"):
        for part in header.split(";"):
            k, _, v = part.strip().partition("=")
            if k == COOKIE:
                return v
    return None


def _same(a: str | None, b: str) -> bool:
    return a is not None and hmac.compare_digest(a.encode(), b.encode())


def _page(message: str = "") -> bytes:
    note = f'<p id="token-error" style="color:#b00">{html.escape(message)}</p>' if message else ""
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>stimnav: access token</title></head>
<body style="font-family:sans-serif;max-width:28em;margin:4em auto">
<h2>stimnav</h2><p>This server needs the access token printed in the terminal where it was started.</p>{note}
<form method="get" action="/"><input id="token" name="token" type="password" autofocus size="32" placeholder="access token">
<button id="token-submit" type="submit">Open</button></form></body></html>""".encode()


def _response(status: int, reason: str, body: bytes = b"", **headers: str):
    h = Headers()
    for k, v in headers.items():
        h[k.replace("_", "-")] = v
    h["Content-Length"] = str(len(body))
    h["Cache-Control"] = "no-store"
    return Response(status, reason, h, body)


def over_tls(connection, request) -> bool:
    """The page reached the browser over TLS: this socket is TLS, or the reverse proxy in front
    says the browser's request was https (X-Forwarded-Proto, or Forwarded: proto=https)."""
    transport = getattr(connection, "transport", None)
    if transport is not None and transport.get_extra_info("ssl_object") is not None:
        return True
    if request.headers.get("X-Forwarded-Proto", "").split(",")[0].strip().lower() == "https":
        return True
    return "proto=https" in request.headers.get("Forwarded", "").replace(" ", "").lower()


def gate_request(token: str, request, tls: bool = False):
    """None when the request may go on to viser; else the response that stops it. Over TLS
    the cookie is `Secure` (never sent back over plain http)."""
    if _same(_cookie_token(request), token):
        return None
    if request.headers.get("Upgrade", "").lower() == "websocket":
        return _response(403, "Forbidden", b"stimnav: access token required\n", Content_Type="text/plain")
    given = parse_qs(urlsplit(request.path).query).get("token", [None])[0]
    if given is not None and _same(given.strip(), token):
        secure = "; Secure" if tls else ""
        return _response(303, "See Other", b"", Location="/", Set_Cookie=f"{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/{secure}")
    msg = "That token is not right; copy it again from the terminal." if given is not None else ""
    return _response(401, "Unauthorized", _page(msg), Content_Type="text/html; charset=utf-8")


def install_gate(viser_server, token: str) -> None:
    """Put the token check in front of viser's HTTP and websocket handler."""

    port = viser_server.get_port()
    servers = [o for o in gc.get_objects() if isinstance(o, Server) and any(s.getsockname()[1] == port for s in (o.sockets or ()))]
    if len(servers) != 1:
        raise RuntimeError(f"cannot find the web server on port {port} to protect it with the access token; refusing to serve without it")
    srv = servers[0]
    inner = srv.process_request

    async def process_request(connection, request):
        stop = gate_request(token, request, tls=over_tls(connection, request))
        if stop is not None:
            return stop
        if inner is None:
            return None
        out = inner(connection, request)
        return await out if inspect.isawaitable(out) else out

    srv.process_request = process_request
