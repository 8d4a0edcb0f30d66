"""The access token from a file or the environment, never only the command line, and its
cookie `Secure` over TLS."""

from __future__ import annotations

import os
import subprocess
import sys
import urllib.error
import urllib.request

import pytest
from websockets.datastructures import Headers
from websockets.http11 import Request

from stimnav.app.access import COOKIE, gate_request, over_tls, token_from_file
from tests.conftest import REPO


def _request(path: str, **headers: str) -> Request:
    h = Headers()
    for k, v in headers.items():
        h[k.replace("_", "-")] = v
    return Request(path, h)


def test_the_cookie_is_secure_over_tls_only():
    plain = gate_request("t0k", _request("/?token=t0k"), tls=False)
    tls = gate_request("t0k", _request("/?token=t0k"), tls=True)
    assert plain.status_code == tls.status_code == 303
    assert "Secure" not in plain.headers["Set-Cookie"]
    assert tls.headers["Set-Cookie"] == f"{COOKIE}=t0k; HttpOnly; SameSite=Strict; Path=/; Secure"


def test_tls_is_seen_on_the_socket_or_from_the_proxy():
    class Transport:
        def __init__(self, ssl):
            self.ssl = ssl

        def get_extra_info(self, key):
            return self.ssl if key == "ssl_object" else None

    class Conn:
        def __init__(self, ssl):
            self.transport = Transport(ssl)

    assert over_tls(Conn(object()), _request("/"))
    assert not over_tls(Conn(None), _request("/"))
    assert over_tls(Conn(None), _request("/", X_Forwarded_Proto="https"))
    assert over_tls(Conn(None), _request("/", Forwarded="for=10.0.0.1; proto=https"))
    assert not over_tls(Conn(None), _request("/", X_Forwarded_Proto="http"))


def test_a_token_file_gives_its_first_line_and_must_be_private(tmp_path):
    f = tmp_path / "token"
    f.write_text("  s3cret-Token \nsecond line\n")
    os.chmod(f, 0o600)
    assert token_from_file(str(f)) == "s3cret-Token"
    os.chmod(f, 0o640)
    with pytest.raises(ValueError, match="chmod 600"):
        token_from_file(str(f))


@pytest.mark.slow
def test_serve_takes_the_token_from_the_environment_and_never_shows_it(tmp_path):
    secret = "env-only-t0ken-4242"
    env = dict(os.environ, PYTHONPATH=str(REPO), STIMNAV_TOKEN=secret)
    p = subprocess.Popen([sys.executable, "-m", "stimnav", "serve", "--port", "0", "--session", str(tmp_path / "s")],
                         cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        lines = []
        for line in p.stdout:
            lines.append(line)
            if line.startswith("press Ctrl-C"):
                break
        url = next(ln for ln in lines if ln.startswith("stimnav serving")).rsplit(" at ", 1)[1].strip()
        assert secret not in "".join(lines) and any("the one given" in ln for ln in lines)
        assert secret.encode() not in open(f"/proc/{p.pid}/cmdline", "rb").read()  # not in `ps`
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(url, timeout=10)
        assert e.value.code == 401
        opener = urllib.request.build_opener(type("NoRedirect", (urllib.request.HTTPRedirectHandler,), {"redirect_request": lambda *a: None}))
        with pytest.raises(urllib.error.HTTPError) as e:
            opener.open(url + "?token=" + secret, timeout=10)
        assert e.value.code == 303 and f"{COOKIE}={secret}" in e.value.headers["Set-Cookie"]
    finally:
        p.terminate()
        p.wait(timeout=20)
