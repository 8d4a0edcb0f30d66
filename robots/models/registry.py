"""The robots stimnav knows, by name. Adding one is its module (a `Robot` subclass that sets
its traits) plus one line in `_ENTRIES`; nothing else asks for a robot by name."""

from __future__ import annotations

import importlib
from collections.abc import Mapping

from stimnav.robots.models.base import Robot

# name -> "module:Class"; imported lazily so listing names stays cheap.
_ENTRIES: dict[str, str | type[Robot]] = {
    "kim2016": "stimnav.robots.models.kim2016:Kim2016",
    "zorn2012": "stimnav.robots.models.zorn2012:Zorn2012",
    "najafi2009": "stimnav.robots.models.najafi2009:Najafi2009",
}


class _Registry(Mapping):
    """name -> Robot subclass (imports the module on first access)."""

    def __getitem__(self, name: str) -> type[Robot]:
        entry = _ENTRIES[name]
        if not isinstance(entry, str):
            return entry
        mod, cls = entry.split(":")
        return getattr(importlib.import_module(mod), cls)

    def __iter__(self):
        return iter(_ENTRIES)

    def __len__(self) -> int:
        return len(_ENTRIES)


ROBOTS: Mapping[str, type[Robot]] = _Registry()


def list_robots() -> list[str]:
    return list(_ENTRIES)


def register(name: str, entry: str | type[Robot]) -> None:
    """Add a robot at run time ("module:Class" or the class itself), e.g. a robot a test or a
    site defines; a name already known is refused."""
    if name in _ENTRIES:
        raise ValueError(f"robot {name!r} is already registered")
    _ENTRIES[name] = entry


def robot_for_tool(tool: str) -> str:
    """The first registered robot that carries `tool` ("coil", "transducer")."""
    for name in _ENTRIES:
        if ROBOTS[name].tool == tool:
            return name
    raise ValueError(f"no robot carries a {tool!r}; robots: {', '.join(list_robots())}")


def get_robot(name: str, **kwargs) -> Robot:
    """An instance of the named robot; keyword arguments go to its constructor."""
    if name not in _ENTRIES:
        raise ValueError(f"unknown robot {name!r}; known robots: {', '.join(list_robots())}")
    return ROBOTS[name](**kwargs)
