"""The Nextion codec and the GUI spec: bytes on the wire, frames decoded whatever the chunking."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, strategies as st

from rig.protocols import nextion as nx
from rig.protocols.nextion_spec import GUI, GuiSpec, SPEC_TOML

ROOT = Path(__file__).resolve().parents[1]


def test_instructions_on_the_wire():
    assert nx.encode(nx.assign_text("main.t_status.txt", "running")) == b'main.t_status.txt="running"\xff\xff\xff'
    assert nx.encode(nx.assign_number("main.j_progress.val", 42)) == b"main.j_progress.val=42\xff\xff\xff"
    assert nx.encode(nx.get("main.n_point.val")) == b"get main.n_point.val\xff\xff\xff"
    assert nx.encode(nx.bkcmd(3)) == b"bkcmd=3\xff\xff\xff"
    assert nx.encode(nx.page("fault")) == b"page fault\xff\xff\xff"
    # A character the ASCII font lacks becomes '?', never a stray 0xFF.
    assert nx.encode('t.txt="5°"') == b't.txt="5?"\xff\xff\xff'


def test_text_is_escaped_and_cut_to_txt_maxl():
    assert nx.quote('say "hi"\nbye') == '"say \\"hi\\"\\rbye"'
    assert nx.quote("abcdefgh", max_len=5) == '"abcd~"'
    with pytest.raises(ValueError):
        nx.bkcmd(4)
    with pytest.raises(ValueError):
        nx.assign_number("x.val", 2**31)


def test_known_frames_decode():
    frames = nx.Decoder().feed(
        b"\x01\xff\xff\xff"                   # success
        b"\x1a\xff\xff\xff"                   # invalid variable
        b"\x00\xff\xff\xff"                   # invalid instruction
        b"\x00\x00\x00\xff\xff\xff"           # startup
        b"\x88\xff\xff\xff"                   # ready
        b"\x65\x00\x06\x00\xff\xff\xff"       # release of main.b_start
        b"\x71\xff\xff\xff\xff\xff\xff\xff"   # the number -1: its payload is FF FF FF FF
        b"\x70abc\xff\xff\xff"
        b"\x24\xff\xff\xff"
        b"\x86\xff\xff\xff\x87\xff\xff\xff")
    assert frames == [nx.Success(), nx.Failure(0x1A), nx.Failure(0x00), nx.Notice("startup"),
                      nx.Notice("ready"), nx.Touch(0, 6, False), nx.Number(-1), nx.Text("abc"),
                      nx.Failure(0x24), nx.Notice("sleep"), nx.Notice("wake")]
    assert frames[1].meaning == "invalid variable name or attribute"
    assert frames[8].meaning == "serial buffer overflow"


def test_every_documented_failure_code_has_a_meaning():
    for code in (0x00, 0x02, 0x03, 0x04, 0x05, 0x06, 0x09, 0x11, 0x12, 0x1A, 0x1B, 0x1C, 0x1D,
                 0x1E, 0x1F, 0x20, 0x23, 0x24):
        frame, = nx.Decoder().feed(bytes([code]) + nx.TERMINATOR)
        assert frame == nx.Failure(code) and "unknown" not in frame.meaning


def test_line_noise_is_reported_and_the_stream_resynchronises():
    frames = nx.Decoder().feed(b"\x65\x01\xff\xff\xff\x01\xff\xff\xff")
    assert frames[0] == nx.Garbled(b"\x65\x01")
    assert frames[-1] == nx.Success()


frames_strategy = st.lists(st.one_of(
    st.just(nx.Success()),
    st.sampled_from(sorted(nx.FAILURES)).map(nx.Failure),
    st.builds(nx.Touch, st.integers(0, 255), st.integers(0, 255), st.booleans()),
    st.builds(nx.CurrentPage, st.integers(0, 255)),
    st.builds(nx.Number, st.integers(-2**31, 2**31 - 1)),
    st.builds(nx.Text, st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=30)),
    st.builds(nx.TouchXY, st.integers(0, 319), st.integers(0, 239), st.booleans(), st.booleans()),
    st.sampled_from(["startup", "ready", "sleep", "wake"]).map(nx.Notice),
), max_size=12)


@given(frames_strategy, st.lists(st.integers(1, 9), max_size=40))
def test_frames_survive_any_chunking(frames, cuts):
    wire = b"".join(nx.encode_frame(f) for f in frames)
    decoder, got, at = nx.Decoder(), [], 0
    for cut in cuts:
        got += decoder.feed(wire[at:at + cut])
        at += cut
    got += decoder.feed(wire[at:])
    assert got == frames


def test_generated_spec_module_matches_gui_toml():
    result = subprocess.run([sys.executable, "-m", "rig.protocols.nextion_spec"], cwd=ROOT,
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert GuiSpec.from_toml(SPEC_TOML.read_text()).doc == GUI.doc


def test_build_instructions_hold_the_spec_tables():
    from rig.protocols.nextion_spec import markdown_tables
    assert markdown_tables(GUI) in (ROOT / "nextion" / "README.md").read_text()


def test_spec_has_what_the_issue_asks_for():
    main = GUI.page("main")
    for name, kind in [("n_point", "number"), ("n_step", "number"), ("b_start", "button"),
                       ("b_stop", "button"), ("t_status", "text"), ("j_progress", "progress"),
                       ("n_image", "number"), ("t_pose", "text"), ("t_msg", "text")]:
        assert main.component(name).type == kind
    assert GUI.page("fault").component("b_ok").command == "ack"
    assert main.component("b_start").reads == ("n_point", "n_step")
    assert GUI.size == (320, 240) and GUI.display == "NX3224T028"
    assert GUI.touched(0, 6).name == "b_start" and GUI.touched(1, 3).name == "b_ok"


def test_resolver_accepts_exactly_the_spec():
    exists = GUI.resolver(lambda: "main")
    assert exists("main") and exists("fault") and exists("bkcmd")
    assert exists("main.t_status.txt") and exists("main.n_point.val") and exists("fault.t_reason.txt")
    assert not exists("main.t_status.val")        # a text has no val
    assert not exists("main.n_point.txt")         # a number has no txt
    assert not exists("main.t_nothing.txt")
    assert not exists("keybdB")
    assert not exists("nosuchvar")


def test_type_check_of_assignments():
    assert GUI.check_instruction('main.t_status.txt="ok"') is None
    assert GUI.check_instruction("main.j_progress.val=5") is None
    assert "takes text" in GUI.check_instruction("main.t_status.txt=5")
    assert "takes a number" in GUI.check_instruction('main.n_image.val="5"')
    assert "txt_maxl" in GUI.check_instruction('main.t_msg.txt="%s"' % ("x" * 100))


def test_a_spec_that_does_not_hold_together_is_refused():
    doc = dict(GUI.doc)
    doc["page"] = [dict(GUI.doc["page"][0], id=3)]
    with pytest.raises(ValueError, match="page ids"):
        GuiSpec(doc)


def test_a_flood_without_terminators_is_bounded_and_summarised():
    decoder = nx.Decoder()
    flood = bytes(range(0, 255)) * 4100          # ~1 MB of bytes that are never FF FF FF
    got = []
    for at in range(0, len(flood), 4096):
        got += decoder.feed(flood[at:at + 4096])
        assert len(decoder._buf) <= nx.MAX_FRAME + 4096
    got += decoder.feed(nx.TERMINATOR + nx.encode_frame(nx.Success()))   # the noise ends
    garbage = [f for f in got if isinstance(f, nx.Garbled)]
    assert sum(g.length for g in garbage) == len(flood)
    assert len(garbage) <= len(flood) // nx.GARBAGE_REPORT + 1   # a line per 64 KiB, not per read
    assert all(len(g.raw) <= nx.GARBLED_KEPT and len(g.summary) < 80 for g in garbage)
    assert got[-1] == nx.Success()                   # and the next real frame still comes through


def test_a_ten_megabyte_flood_in_one_read_is_chewed_quickly():
    import time
    decoder = nx.Decoder()
    t0 = time.process_time()
    got = decoder.feed(b"\x00" * (10 << 20) + nx.TERMINATOR + nx.encode_frame(nx.Success()))
    assert time.process_time() - t0 < 5.0            # was 14.9 s; now linear (well under 1 s)
    assert got[-1] == nx.Success() and sum(f.length for f in got[:-1]) == 10 << 20
    assert len(got) <= (10 << 20) // nx.GARBAGE_REPORT + 2


@pytest.mark.parametrize("state", [2, 0x7F, 0xFE])
def test_a_touch_with_a_state_byte_neither_press_nor_release_is_dropped(state):
    touch, touch_xy = bytes([nx.TOUCH, 0, 6, state]), bytes([nx.TOUCH_XY, 0, 10, 0, 20, state])
    frames = nx.Decoder().feed(touch + nx.TERMINATOR + touch_xy + nx.TERMINATOR + nx.encode_frame(nx.Success()))
    # one garbage run, reported before the next real frame: its bytes are the two frames' bodies
    assert frames == [nx.Garbled(touch + touch_xy, 0), nx.Success()]
