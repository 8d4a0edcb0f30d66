"""One JSON encoder for every line stimnav writes: the robots' session record, the app's
session record and the CLI's --json output write NaN and inf as null, never a NaN token."""

from __future__ import annotations

import enum
import io
import json
import math
from contextlib import redirect_stdout

import numpy as np
import pytest
from pydantic import BaseModel

from stimnav.app.cli import print_json
from stimnav.app.session import RECORD_FILE, Session
from stimnav.robots.io.record import SessionRecord, dumps, read_record


class _Kind(enum.Enum):
    A = "a"


class _Model(BaseModel):
    x: float
    name: str


PAYLOAD = {"nan": float("nan"), "inf": np.float64(np.inf), "arr": np.array([1.0, np.nan, -np.inf]),
           "i": np.int64(3), "mode": _Kind.A, "model": _Model(x=1.5, name="m"), "ok": np.bool_(True)}
EXPECTED = {"nan": None, "inf": None, "arr": [1.0, None, None], "i": 3, "mode": "a",
            "model": {"x": 1.5, "name": "m"}, "ok": True}


def _strict(text: str):
    """json.loads that refuses the NaN / Infinity tokens Python would otherwise accept."""
    def bad(token):
        raise AssertionError(f"{token} written: JSON has no such value")
    return json.loads(text, parse_constant=bad)


def test_dumps_writes_non_finite_as_null():
    assert _strict(dumps(PAYLOAD)) == EXPECTED
    with pytest.raises(TypeError, match="cannot record"):
        dumps({"x": object()})


def test_robot_record_and_app_session_record_agree(tmp_path):
    with SessionRecord(tmp_path / "run.jsonl") as rec:
        rec.append("probe", 0.5, **PAYLOAD)
    row = [e for e in read_record(tmp_path / "run.jsonl").entries if e["kind"] == "probe"][0]
    assert row["data"] == EXPECTED
    _strict((tmp_path / "run.jsonl").read_text().splitlines()[-1])

    s = Session.open(tmp_path / "s", "colin27", "kim2016", "transducer")
    s.record("probe", **PAYLOAD)
    line = (tmp_path / "s" / RECORD_FILE).read_text().splitlines()[-1]
    got = _strict(line)
    assert {k: got[k] for k in EXPECTED} == EXPECTED
    assert math.isfinite(got["t"]) and got["kind"] == "probe"


def test_cli_json_output_uses_the_same_encoder():
    buf = io.StringIO()
    with redirect_stdout(buf):
        print_json(PAYLOAD)
    assert _strict(buf.getvalue()) == EXPECTED
