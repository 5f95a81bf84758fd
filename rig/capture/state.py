"""The states of a capture session, which the daemon also names as its own (`vlp-rig run`'s
status and screen): standby, running, done, error. A module of its own so that the daemon can
name them without importing the session's I/O."""

from __future__ import annotations

from enum import Enum


class SessionState(str, Enum):
    STANDBY = "standby"
    RUNNING = "running"
    DONE = "done"
    ERROR = "error"

    def __str__(self) -> str:
        return self.value
