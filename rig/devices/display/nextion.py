"""Nextion touchscreen driver over a serial port (pyserial URL), on the codec in rig.protocols.nextion.

One thread owns the port: it connects (and reconnects after an unplug or a display restart),
sets bkcmd=3 so every instruction is answered, writes what changed in the view, reads touches,
and on a button release reads the entries back (`get main.n_point.val`) and hands the command
to the daemon. Names and ids come from the GUI spec (nextion/gui.toml). Every component is
global, so writes name their page and succeed whichever page the display shows.

Every return code is handled: success; each failure is logged with its meaning and kept in
`status()["rejected"]`; a buffer overflow (0x24) makes the whole view be written again; a
restart (startup frame or 0x88 ready) makes the driver connect again, since bkcmd and the page
are reset; sleep and wake are logged, and waking writes the whole view; touches on components
without a command, touch coordinates and transparent-data/upgrade notices are logged and ignored.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
import serial

from rig.devices.display.base import Display, DisplayCommand, OnCommand, ScreenView
from rig.errors import DeviceError
from rig.protocols import nextion as nx
from rig.protocols.nextion_spec import GUI, GuiSpec

log = logging.getLogger("rig.display.nextion")

# Colours (RGB565) of the status line.
STATE_COLOURS = {"standby": 0, "running": 1024, "done": 1024, "error": 63488}
MAX_MISSES = 2   # unanswered instructions in a row before the link counts as lost
# A page change (or `ref`) redraws the whole screen, ≈ 400 ms measured on a Nextion (nextion-tools'
# NX4832T035 model), during which the display executes nothing: its answer, or the next
# instruction's, may come that much later than the reply timeout allows for.
REDRAW_ALLOWANCE_S = 1.0
_REDRAWS = ("page ", "ref ")
MAX_REJECTED = 50   # refused instructions kept for status()


class DisplayLost(DeviceError):
    """The display stopped answering or its port went away."""


class NextionDisplay(Display):
    def __init__(self, port: str, baudrate: int = 9600, spec: GuiSpec | None = None,
                 reply_timeout_s: float = 0.5, reconnect_s: float = 1.0,
                 redraw_allowance_s: float = REDRAW_ALLOWANCE_S):
        if not port:
            raise DeviceError("display: no serial port configured ([display] port)")
        self.port_url = port
        self.baudrate = baudrate
        self.spec = spec or GUI
        self.reply_timeout_s = reply_timeout_s
        self.reconnect_s = reconnect_s
        self.redraw_allowance_s = redraw_allowance_s
        self._redraw_until = 0.0        # until then the display may still be redrawing
        self._port: serial.SerialBase | None = None
        self._decoder = nx.Decoder(self.spec.encoding)
        self._inbox: collections.deque = collections.deque()     # decoded, not yet looked at
        self._pending: collections.deque = collections.deque()   # unsolicited frames met mid-reply
        self._on_command: OnCommand = lambda command: None
        self._view = ScreenView()
        self._shown: dict[str, object] = {}     # what the display confirmed holding
        self._page: str | None = None
        self._wake = threading.Event()
        self._lock = threading.Lock()
        self._closing = False
        self._thread: threading.Thread | None = None
        self._misses = 0
        self.model = ""
        self.connected = False
        self.rejected: list[tuple[str, str]] = []   # (instruction, meaning), the latest MAX_REJECTED
        self.last_error = ""
        self.connects = 0
        self._rejected_total = 0

    # ---- the interface -------------------------------------------------------------

    def start(self, on_command: OnCommand) -> None:
        self._on_command = on_command
        self._thread = threading.Thread(target=self._run, name="nextion-io", daemon=True)
        self._thread.start()

    def show(self, view: ScreenView) -> None:
        with self._lock:
            self._view = view
        self._wake.set()

    def status(self) -> dict:
        return {"backend": "nextion", "port": self.port_url, "connected": self.connected,
                "model": self.model, "rejected": self._rejected_total, "last_error": self.last_error}

    def flush(self, timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not self._holds_view() and time.monotonic() < deadline:
            time.sleep(0.02)
        return self._holds_view()

    def _holds_view(self) -> bool:
        with self._lock:
            view = self._view
        return (self.connected and self._page == _page_for(view)
                and all(self._shown.get(key) == value for key, value in self._values_for(view).items()))

    def wait_connected(self, timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not self.connected and time.monotonic() < deadline:
            time.sleep(0.02)
        return self.connected

    def close(self) -> None:
        self._closing = True
        self._wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self._drop("closed")

    # ---- the port thread -------------------------------------------------------------

    def _run(self) -> None:
        while not self._closing:
            if self._port is None:
                try:
                    self._connect()
                except (DeviceError, serial.SerialException, OSError) as exc:
                    self._drop(f"cannot reach the display at {self.port_url}: {exc}")
                    self._wake.wait(self.reconnect_s)
                    self._wake.clear()
                    continue
            try:
                self._serve_once()
            except (DisplayLost, serial.SerialException, OSError) as exc:
                self._drop(f"display lost: {exc}")

    def _serve_once(self) -> None:
        while self._pending:
            self._handle(self._pending.popleft())
        if self._wake.is_set():
            self._wake.clear()
            self._push()
        frame = self._next_frame(0.05)
        if frame is not None:
            self._handle(frame)

    def _connect(self) -> None:
        self._port = serial.serial_for_url(self.port_url, baudrate=self.baudrate, timeout=0.05,
                                           write_timeout=2, exclusive=True)   # ours alone (flock)
        self._decoder = nx.Decoder(self.spec.encoding)
        self._inbox.clear()
        self._pending.clear()
        self._misses = 0
        # End whatever half instruction the display holds; its answer (a failure) is dropped.
        self._port.write(nx.TERMINATOR)
        self._drain(0.1)
        answer = self._transact(nx.CONNECT, nx.Comok)
        if not isinstance(answer, nx.Comok):
            raise DeviceError(f"display did not answer `connect` ({answer})")
        self.model = answer.model
        self._expect_success(nx.bkcmd(nx.BKCMD_ALL))
        self._shown.clear()
        self._page = None
        self.connected = True
        self.connects += 1
        self.last_error = ""
        log.info("display %s connected on %s", self.model or "?", self.port_url)
        self._push()

    def _drop(self, reason: str) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass
        if self.connected or reason != self.last_error:
            if reason != "closed":
                log.warning("%s", reason)
        self.connected = False
        if reason != "closed":
            self.last_error = reason

    # ---- writing the view ----------------------------------------------------------------

    def _push(self) -> None:
        with self._lock:
            view = self._view
        wanted = self._values_for(view)
        for key, value in wanted.items():
            if self._shown.get(key) != value:
                comp = self.spec.component(key.rsplit(".", 1)[0])
                text = (nx.assign_text(key, _for_font(value), comp.txt_maxl) if isinstance(value, str)
                        else nx.assign_number(key, value))
                # A rejected value is not sent again until it changes: the HMI lacks that name.
                if self._expect_success(text) is not None:
                    self._shown[key] = value
        page = _page_for(view)
        if self._page != page and self._expect_success(nx.page(page)) is not None:
            self._page = page

    def _values_for(self, view: ScreenView) -> dict[str, object]:
        main = self.spec.page("main")
        values: dict[str, object] = {
            main.component("t_status").attr("txt"): view.status_line,
            main.component("t_status").attr("pco"): STATE_COLOURS.get(view.state, 0),
            main.component("j_progress").attr("val"): _percent(view.done, view.total),
            main.component("n_image").attr("val"): view.done,
            main.component("n_total").attr("val"): view.total,
            main.component("t_pose").attr("txt"): view.pose,
            main.component("t_msg").attr("txt"): view.message,
            self.spec.component("fault.t_reason").attr("txt"): view.fault or "",
        }
        if view.survey is not None:
            values.update(self._survey_values(view.survey))
        if view.entries is not None:
            point, step = view.entries
            for name, text in (("n_point", point), ("n_step", step)):
                try:
                    values[main.component(name).attr("val")] = int(float(text))
                except ValueError:
                    pass
        return values

    def _survey_values(self, survey) -> dict[str, object]:
        page = self.spec.page("survey")
        return {page.component(name).attr("txt"): text for name, text in
                (("t_pinned", survey.pinned), ("t_next", survey.next), ("t_loose", survey.loose),
                 ("t_sframe", survey.frame))}

    def _expect_success(self, instruction: str) -> bool | None:
        """True when carried out, False when refused, None when unanswered (tried again later)."""
        answer = self._transact(instruction, nx.Success)
        if isinstance(answer, nx.Success):
            return True
        if answer is None:
            log.debug("no answer to %r; trying again", instruction)
            self._wake.set()
            return None
        self._rejected(instruction, answer)
        return False

    def _rejected(self, instruction: str, answer) -> None:
        meaning = answer.meaning if isinstance(answer, nx.Failure) else f"unexpected answer {answer}"
        log.warning("display rejected %r: %s", instruction, meaning)
        self.rejected = self.rejected[-(MAX_REJECTED - 1):] + [(instruction, meaning)]
        self._rejected_total += 1
        if isinstance(answer, nx.Failure) and answer.code == 0x24:
            self._resend_all()

    def _resend_all(self) -> None:
        self._shown.clear()
        self._page = None
        self._wake.set()

    # ---- reading ----------------------------------------------------------------------

    def _transact(self, instruction: str, want: type | tuple[type, ...]):
        """Send one instruction and wait for its answer: a frame of type `want`, or a Failure.
        Touches and notices that arrive meanwhile are kept for later."""
        port = self._port
        if port is None:
            raise DisplayLost("not connected")
        port.write(nx.encode(instruction, self.spec.encoding))
        now = time.monotonic()
        if instruction.startswith(_REDRAWS):
            self._redraw_until = now + self.redraw_allowance_s
        deadline = max(now, self._redraw_until) + self.reply_timeout_s
        while time.monotonic() < deadline:
            frame = self._next_frame(0.02)
            if frame is None:
                continue
            if isinstance(frame, want) or isinstance(frame, nx.Failure):
                self._misses = 0
                return frame
            if isinstance(frame, (nx.Touch, nx.TouchXY, nx.Notice, nx.CurrentPage, nx.Garbled)):
                self._pending.append(frame)
            else:
                log.debug("stray answer %s while waiting for %s", frame, want)
        self._misses += 1
        if self._misses >= MAX_MISSES:
            raise DisplayLost(f"no answer to {instruction!r} within {deadline - now:.2f} s")
        return None

    def _next_frame(self, timeout_s: float):
        """One frame: from what was already decoded, else from the port within `timeout_s`."""
        if not self._inbox:
            self._inbox.extend(self._read_frames(timeout_s))
        return self._inbox.popleft() if self._inbox else None

    def _read_frames(self, timeout_s: float) -> list:
        port = self._port
        if port is None:
            raise DisplayLost("not connected")
        port.timeout = timeout_s
        first = port.read(1)
        if not first:
            return []
        data = first + port.read(port.in_waiting or 0)
        return self._decoder.feed(data)

    def _drain(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            frame = self._next_frame(0.02)
            if frame is not None and not isinstance(frame, (nx.Failure, nx.Success, nx.Garbled)):
                self._pending.append(frame)

    def _read_entry(self, name: str) -> str | None:
        comp = self.spec.page("main").component(name)
        answer = self._transact(nx.get(comp.attr("val")), (nx.Number, nx.Text))
        if isinstance(answer, nx.Number):
            return "" if comp.empty_val is not None and answer.value == comp.empty_val else str(answer.value)
        if isinstance(answer, nx.Failure):
            self._rejected(nx.get(comp.attr("val")), answer)
        # A text answer (an entry built as a text box) is passed on as typed.
        return answer.value if isinstance(answer, nx.Text) else None

    # ---- what the display says on its own -------------------------------------------------------

    def _handle(self, frame) -> None:
        if isinstance(frame, nx.Touch):
            self._touched(frame)
        elif isinstance(frame, nx.Notice):
            self._notice(frame.what)
        elif isinstance(frame, nx.Failure):
            self._rejected("(unsolicited)", frame)
        elif isinstance(frame, nx.Garbled):
            log.warning("display sent bytes that form no frame: %s (baud rate %d right?)", frame.summary, self.baudrate)
        else:
            log.debug("display: %s", frame)

    def _touched(self, touch: nx.Touch) -> None:
        comp = self.spec.touched(touch.page, touch.component)
        if comp is None or comp.command is None:
            log.debug("touch on page %d component %d: nothing to do", touch.page, touch.component)
            return
        if touch.pressed:
            return   # commands act on release, as a person expects a button to
        values = {name: self._read_entry(name) for name in comp.reads}
        log.info("screen: %s pressed %s", comp.name, values or "")
        self._on_command(DisplayCommand(comp.command, values))

    def _notice(self, what: str) -> None:
        if what in ("startup", "ready"):
            log.warning("display restarted; connecting again")
            raise DisplayLost("the display restarted")
        if what == "wake":
            self._resend_all()
        log.info("display: %s", what)


def _page_for(view: ScreenView) -> str:
    return "fault" if view.fault else "survey" if view.survey else "main"


def _for_font(text: str) -> str:
    """The GUI's fonts are ASCII: spell out the non-ASCII signs the rig's messages use."""
    return text.replace("°", " deg").replace("±", "+-")


def _percent(done: int, total: int) -> int:
    return max(0, min(100, round(100 * done / total))) if total > 0 else 0
