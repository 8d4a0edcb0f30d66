"""`stimnav serve` from the command line: defaults, loopback, bad options."""

from __future__ import annotations

import pytest

import os
import subprocess
import sys
import urllib.request

from tests.conftest import REPO, assert_one_line_error, run_cli


@pytest.mark.slow
def test_serve_with_no_arguments_binds_loopback_with_the_builtin_head(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.Popen(
        [sys.executable, "-m", "stimnav", "serve"], cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        url = None
        for line in p.stdout:  # the URL line is printed once the server is up
            if line.startswith("stimnav serving"):
                url = line.rsplit(" at ", 1)[1].strip()
                assert "colin27" in line and "kim2016" in line and "transducer" in line
                break
        assert url is not None, p.stderr.read()
        assert url.startswith("http://127.0.0.1:"), url
        html = urllib.request.urlopen(url, timeout=10).read().decode()
        assert "<html" in html.lower()
        # The session folder defaults to ./sessions/<subject> and is autosaved at start.
        assert (tmp_path / "sessions" / "colin27" / "session.json").is_file()
    finally:
        p.terminate()
        p.wait(timeout=10)


@pytest.mark.slow
def test_serve_rejects_bad_options(tmp_path):
    assert_one_line_error(run_cli("serve", "--robot", "nope", "--port", "0", "--session", tmp_path / "s"), "--robot", "kim2016")
    assert_one_line_error(run_cli("serve", "--subject", "nobody", "--port", "0", "--session", tmp_path / "s"), "nobody")
    assert_one_line_error(run_cli("serve", "--port", "70000"), "--port")
