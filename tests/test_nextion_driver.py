"""The Nextion driver against nextion-tools' emulated display, with the resolver from the GUI spec.

Each test checks what the emulated screen ends up holding, that no instruction the driver sent was
rejected or broke the spec's types, and what a touch hands to the rig.
"""

from __future__ import annotations

import queue
import socket
import time

import pytest
from nextion_tools.emu import TcpServer

from rig.devices.display.base import ScreenView
from rig.devices.display.nextion import NextionDisplay
from rig.devices.display.sim import SimDisplay, emulated_display
from rig.protocols import nextion as nx
from rig.protocols.nextion_spec import GUI


def wait_until(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def sent(emulator):
    """Instructions the driver sent, less the bare terminator it opens with to clear the line."""
    return [c for c in emulator.commands if c]


def assert_nothing_rejected(emulator):
    assert [e for e in emulator.errors if e[0]] == []
    problems = [GUI.check_instruction(c) for c in sent(emulator)]
    assert [p for p in problems if p] == []


@pytest.fixture
def screen():
    commands = queue.Queue()
    display = SimDisplay()
    display.start(commands.put)
    display.commands = commands
    # a person touches what the screen shows: wait for the driver to have put up the main page
    assert wait_until(lambda: display.emulator.page == "main", timeout=20.0), "main page never shown"
    yield display
    display.close()


def test_connect_sets_bkcmd_and_shows_the_main_page(screen):
    emu = screen.emulator
    assert wait_until(lambda: emu.page == "main")
    assert emu.bkcmd == 3
    assert sent(emu)[:2] == ["connect", "bkcmd=3"]
    assert screen.status()["model"] == "NX3224T028_011R"
    assert_nothing_rejected(emu)


def test_view_reaches_the_screen(screen):
    screen.show(ScreenView(state="running", detail="point 6, step 40 deg", done=3, total=9,
                           pose="x 1.62 y 1.01 z 0.26 m yaw 140", entries=("6", "40")))
    expected = {("main.t_status", "txt"): "running: point 6, step 40 deg", ("main.j_progress", "val"): 33,
                ("main.n_image", "val"): 3, ("main.n_total", "val"): 9,
                ("main.t_pose", "txt"): "x 1.62 y 1.01 z 0.26 m yaw 140",
                ("main.n_point", "val"): 6, ("main.n_step", "val"): 40}
    assert wait_until(lambda: all(screen.shows(*key) == value for key, value in expected.items())), \
        {key: screen.shows(*key) for key in expected}
    assert_nothing_rejected(screen.emulator)


def test_only_what_changed_is_written_again(screen):
    screen.show(ScreenView(state="running", done=1, total=9))
    first = {("main.t_status", "txt"): "running", ("main.j_progress", "val"): 11,
             ("main.n_image", "val"): 1, ("main.n_total", "val"): 9}
    assert wait_until(lambda: all(screen.shows(*key) == value for key, value in first.items()))   # the whole view
    mark = len(sent(screen.emulator))
    screen.show(ScreenView(state="running", done=2, total=9))
    assert wait_until(lambda: screen.shows("main.n_image", "val") == 2)
    time.sleep(0.2)
    assert sent(screen.emulator)[mark:] == ["main.j_progress.val=22", "main.n_image.val=2"]


def test_start_release_reads_the_entries_back(screen):
    screen.enter("n_point", 6)
    screen.enter("n_step", 40)
    screen.press("b_start")
    command = screen.commands.get(timeout=5)
    assert command.command == "start" and command.values == {"n_point": "6", "n_step": "40"}
    assert "get main.n_point.val" in sent(screen.emulator)
    assert_nothing_rejected(screen.emulator)


def test_an_empty_point_and_a_text_entry_are_passed_on_as_typed(screen):
    screen.enter("n_step", 40)
    screen.press("b_start")          # n_point still holds 0: nothing entered
    assert screen.commands.get(timeout=5).values == {"n_point": "", "n_step": "40"}
    screen.enter("n_step", "fast")   # an entry built as a text box answers with text
    screen.press("b_start")
    assert screen.commands.get(timeout=5).values["n_step"] == "fast"


def test_stop_and_fault_acknowledge(screen):
    screen.press("b_stop")
    assert screen.commands.get(timeout=5).command == "stop"
    screen.show(ScreenView(state="error", detail="servo fault", fault="servo: overload"))
    assert wait_until(lambda: screen.emulator.page == "fault")
    assert screen.shows("fault.t_reason") == "servo: overload"
    screen.press("b_ok", page="fault")
    assert screen.commands.get(timeout=5).command == "ack"
    screen.show(ScreenView(state="standby"))
    assert wait_until(lambda: screen.emulator.page == "main")
    assert_nothing_rejected(screen.emulator)


def test_touches_without_a_command_are_ignored(screen):
    screen.emulator.send_touch_event(GUI.component("main.t_status").id, False, "main")
    screen.emulator.send_touch_event(GUI.component("main.b_start").id, True, "main")   # a press
    time.sleep(0.3)
    assert screen.commands.empty()


def test_a_restarted_display_is_set_up_again(screen):
    screen.show(ScreenView(state="done", done=9, total=9))
    assert wait_until(lambda: screen.shows("main.n_image", "val") == 9)
    screen.emulator.power_cycle()                   # forgets bkcmd and everything shown
    screen.emulator.send_frame(nx.READY)
    assert wait_until(lambda: screen.emulator.bkcmd == 3 and screen.shows("main.n_image", "val") == 9)
    assert screen.shows("main.t_status") == "done"
    assert screen.connects == 2


def test_buffer_overflow_makes_the_whole_view_be_written_again(screen):
    screen.show(ScreenView(state="running", done=4, total=9))
    assert wait_until(lambda: screen.shows("main.n_image", "val") == 4)
    screen.emulator.components.clear()              # what the display lost
    screen.emulator.send_frame(0x24)
    assert wait_until(lambda: screen.shows("main.n_image", "val") == 4 and screen.emulator.get("main.t_status.txt"))
    assert ("(unsolicited)", "serial buffer overflow") in screen.rejected


def test_a_rejected_instruction_is_logged_and_the_rest_still_written():
    display = SimDisplay()
    spec_says = display.emulator.resolver
    display.emulator.resolver = lambda key: key != "main.t_pose.txt" and spec_says(key)   # an HMI without t_pose
    try:
        display.start(lambda c: None)
        display.show(ScreenView(state="running", done=5, total=9, pose="x 1 y 2", message="ok"))
        assert wait_until(lambda: display.shows("main.t_msg") == "ok")   # written after t_pose
        assert display.shows("main.n_image", "val") == 5
        assert ('main.t_pose.txt="x 1 y 2"', "invalid variable name or attribute") in display.rejected
        # Rejected twice (the first, empty view and this one), and still connected.
        assert display.status()["rejected"] == 2 and display.status()["connected"]
        # The same refused value is not sent again; other changes still go through.
        display.show(ScreenView(state="running", done=6, total=9, pose="x 1 y 2", message="still ok"))
        assert wait_until(lambda: display.shows("main.t_msg") == "still ok")
        assert display.status()["rejected"] == 2
    finally:
        display.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_reconnects_after_the_display_goes_away():
    port = free_port()
    first = emulated_display(GUI, TcpServer(port=port))
    driver = NextionDisplay(f"socket://127.0.0.1:{port}", reply_timeout_s=0.3, reconnect_s=0.1)
    try:
        driver.start(lambda c: None)
        driver.show(ScreenView(state="running", done=2, total=9))
        assert wait_until(lambda: first.get("main.n_image.val") == 2)
        first.close()                                   # unplugged
        assert wait_until(lambda: not driver.connected)
        assert "display" in driver.status()["last_error"]
        driver.show(ScreenView(state="running", done=3, total=9))
        second = emulated_display(GUI, TcpServer(port=port))   # plugged back
        try:
            # The driver sends the values, then the page: wait for the whole view, not its first part.
            assert wait_until(lambda: second.get("main.n_image.val") == 3 and second.page == "main"
                              and driver.connected, timeout=10)
            assert second.bkcmd == 3
            assert_nothing_rejected(second)
        finally:
            second.close()
    finally:
        driver.close()


def test_a_silent_port_is_not_a_display():
    port = free_port()
    listener = socket.create_server(("127.0.0.1", port))   # accepts, never answers
    driver = NextionDisplay(f"socket://127.0.0.1:{port}", reply_timeout_s=0.2, reconnect_s=0.1)
    try:
        driver.start(lambda c: None)
        assert wait_until(lambda: "did not answer" in driver.status()["last_error"])
        assert not driver.connected
    finally:
        driver.close()
        listener.close()


def test_a_touch_in_the_same_read_as_an_answer_is_not_lost():
    """A scripted display that sends its answer to bkcmd=3 and a touch in one write."""
    port = free_port()
    server = socket.create_server(("127.0.0.1", port))
    touch = nx.encode_frame(nx.Touch(0, GUI.component("main.b_start").id, False))

    def display():
        conn, _ = server.accept()
        buf = b""
        while True:
            data = conn.recv(4096)
            if not data:
                return
            buf += data
            while nx.TERMINATOR in buf:
                line, buf = buf.split(nx.TERMINATOR, 1)
                if line == b"connect":
                    conn.sendall(nx.encode_frame(nx.Comok("comok 1,30601-0,NX3224T028_011R,163,61488,0,4194304")))
                elif line == b"bkcmd=3":
                    conn.sendall(nx.encode_frame(nx.Success()) + touch)
                elif line.startswith(b"get "):
                    conn.sendall(nx.encode_frame(nx.Number(6 if b"n_point" in line else 40)))
                elif line:
                    conn.sendall(nx.encode_frame(nx.Success()))

    import threading
    threading.Thread(target=display, daemon=True).start()
    commands = queue.Queue()
    driver = NextionDisplay(f"socket://127.0.0.1:{port}", reconnect_s=0.1)
    try:
        driver.start(commands.put)
        command = commands.get(timeout=5)
        assert command.command == "start" and command.values == {"n_point": "6", "n_step": "40"}
    finally:
        driver.close()
        server.close()


@pytest.mark.parametrize("redraw_s", [0.4, 1.2])
def test_a_page_redraw_slower_than_the_reply_timeout_does_not_drop_the_link(redraw_s):
    """A Nextion executes nothing while it redraws a page (≈ 0.4 s measured; 1.2 s is a slow or
    busy one): the instructions after `page` are answered late, not lost."""
    commands = queue.Queue()
    display = SimDisplay(flow_model=True, redraw_s=redraw_s)
    try:
        display.start(commands.put)
        for round_ in range(2):
            display.show(ScreenView(state="error", detail=f"fault {round_}", fault="servo overload"))
            assert wait_until(lambda: display.shows("fault.t_reason") == "servo overload", 10)
            display.show(ScreenView(state="standby", detail=f"ready {round_}", message="ok"))
            assert wait_until(lambda: display.emulator.page == "main"
                              and display.shows("main.t_msg") == "ok", 10)
        assert display.connects == 1 and display.last_error == "", display.last_error
    finally:
        display.close()
