"""Who may move the robot: one browser at a time holds control; everyone else watches."""

from __future__ import annotations

import threading


class ControlError(PermissionError):
    """A client tried to command the robot without holding control."""


class Control:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.holder: int | None = None

    def take(self, client_id: int) -> bool:
        """Take control if nobody holds it (or the caller already does)."""
        with self._lock:
            if self.holder is None or self.holder == client_id:
                self.holder = client_id
                return True
            return False

    def release(self, client_id: int) -> bool:
        with self._lock:
            if self.holder == client_id:
                self.holder = None
                return True
            return False

    def holds(self, client_id: int) -> bool:
        return self.holder == client_id

    def require(self, client_id: int | None) -> None:
        if client_id is None or self.holder != client_id:
            raise ControlError("this browser does not hold control of the robot; press 'Take control' first")
