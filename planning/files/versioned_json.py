"""One reader for stimnav's own versioned JSON files (the subject manifest, the session state):
the text parsed, a version newer than this stimnav refused, the model validated, and every
failure one line naming the file, the line or field, and what to do."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from stimnav.planning.files.bounded_read import read_text

M = TypeVar("M", bound=BaseModel)


def read_versioned_json(path: Path, model: type[M], max_version: int, error: type[Exception], *,
                        what: str, fix: str = "") -> M:
    """`model` validated from the JSON file at `path`; raises `error` (one line) when the file is
    not JSON, is of a newer format version than `max_version`, or does not fit the model. `what`
    names the format ("subject format"), `fix` says what to do with a broken file."""
    tail = f"; {fix}" if fix else ""
    try:
        text = read_text(path, what=str(path))  # bounded: a file read whole
    except ValueError as e:
        raise error(f"{e}{tail}") from None
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{path} is not valid JSON (line {e.lineno}: {e.msg}){tail}") from None
    if isinstance(raw, dict) and isinstance(raw.get("version"), int) and raw["version"] > max_version:
        raise error(f"{path} is {what} version {raw['version']}; this stimnav reads up to {max_version}: upgrade stimnav")
    try:
        return model.model_validate(raw)
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(str(x) for x in err["loc"]) or "(top level)"
        raise error(f"{path}: field {where}: {err['msg']}{tail}") from None
