"""The touchscreen as the daemon sees it: a view to show, commands that come back.

The daemon never speaks a display's protocol. It hands the display a `ScreenView` (what the
screen should show now) whenever something changes, and receives `DisplayCommand`s (a button a
person released, with the entries read back from the screen). Backends: `nextion` (the real
NX3224T028 on a serial port), `sim` (the same driver against an emulated display on a pty), and
`none` (headless: shows nothing, never commands).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Callable


@dataclass(frozen=True)
class SurveyView:
    """The self-survey's walk guidance, as lines a person reads at the rig."""
    pinned: str = ""                  # "7/12 pinned ±1 cm"
    next: str = ""                    # "go to x 1.20 y 0.80 m, heading 90°"
    loose: str = ""                   # the luminaires still loose, or why nothing is solved yet
    frame: str = ""                   # the latest frame


@dataclass(frozen=True)
class ScreenView:
    """What the screen should show. The display decides how (pages, components)."""
    state: str = "standby"            # standby / running / done / error
    detail: str = ""                  # why (error), or what (point and step while running)
    done: int = 0                     # images written in this session
    total: int = 0                    # images the session will take
    pose: str = ""                    # the last pose, when positioning is on
    message: str = ""                 # a one-line answer to what was just entered
    fault: str | None = None          # a fault to show on its own page until acknowledged
    entries: tuple[str, str] | None = None   # (point, step) to show in the entry fields
    survey: SurveyView | None = None  # walk guidance: shown on its own page while set

    @property
    def status_line(self) -> str:
        return f"{self.state}: {self.detail}" if self.detail else self.state


@dataclass(frozen=True)
class DisplayCommand:
    """A button a person released: `command` is start / stop / ack; `values` the entries read
    back from the screen as text ("" where nothing was entered, None where it could not be read)."""
    command: str
    values: dict[str, str | None] = field(default_factory=dict)


OnCommand = Callable[[DisplayCommand], None]


class Display(ABC):
    @abstractmethod
    def start(self, on_command: OnCommand) -> None:
        """Connect (retrying in the background) and begin delivering commands."""

    @abstractmethod
    def show(self, view: ScreenView) -> None:
        """Make the screen show `view`; returns at once (the display's own thread writes)."""

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until the screen holds the last view shown (or `timeout_s` passes): True if it does."""
        return True

    def status(self) -> dict:
        """A short account for `vlp-rig ctl status`: connected, model, rejected instructions."""
        return {"backend": type(self).__name__}

    def close(self) -> None:
        """Stop and release the port; safe to call twice."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class NoDisplay(Display):
    """Headless: the rig is driven through `vlp-rig ctl` only."""

    def start(self, on_command: OnCommand) -> None:
        pass

    def show(self, view: ScreenView) -> None:
        pass

    def status(self) -> dict:
        return {"backend": "none", "connected": False}
