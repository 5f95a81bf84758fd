"""What a person watching a long command sees when stderr is not a terminal (a pipe, a log, the
journal): a line after the first step, one every few seconds with the count and the time left, and
one at the end; never a bar's carriage returns, never nothing for minutes."""

from __future__ import annotations

import io

from rig.progress import Progress, progress
from rig.text import duration


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_plain_lines_say_the_count_the_time_so_far_and_the_time_left():
    clock, out = Clock(), io.StringIO()
    with Progress(60, "simulate", stream=out, clock=clock, every_s=5.0) as bar:
        for _ in range(60):
            clock.now += 2.0           # two seconds a frame
            bar.update()
    lines = out.getvalue().splitlines()
    assert lines[0] == "simulate: 1/60 frames, 2.0 s so far, about 1 min 58 s left"
    assert lines[1] == "simulate: 4/60 frames, 8.0 s so far, about 1 min 52 s left"
    assert lines[-1] == "simulate: 60/60 frames, 2 min 00 s so far"
    counts = [int(line.split("/")[0].rsplit(" ", 1)[1]) for line in lines]
    assert max(b - a for a, b in zip(counts, counts[1:])) == 3     # a line every 6 s of work, not more often
    assert "\r" not in out.getvalue()


def test_one_step_says_nothing_and_an_unknown_total_counts_up():
    out = io.StringIO()
    assert list(progress([7], "locate", "image", stream=out)) == [7]
    assert out.getvalue() == ""
    clock = Clock()
    with Progress(None, "calibrate: views", "view", stream=out, clock=clock) as bar:
        clock.now += 12
        bar.update()
    assert out.getvalue() == "calibrate: views: 1 view, 12 s so far\n"


def test_durations_read_as_a_person_says_them():
    assert [duration(s) for s in (0.42, 12.4, 188, 3725)] == ["0.4 s", "12 s", "3 min 08 s", "1 h 02 min"]


def test_simulate_says_how_far_it_has_got(tmp_path, capsys):
    from rig.cli import main

    assert main(["simulate", "--out", str(tmp_path / "s"), "--points", "6", "--step", "160", "--binning", "8",
                 "--no-dng"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("rendering 3 frames (410x308)")
    assert err[1].startswith("simulate: 1/3 frames, ") and err[1].endswith(" left")
    assert err[-1].startswith("simulate: 3/3 frames, ")


def test_locate_in_a_pipe_prints_no_bar_and_with_json_says_how_far_it_has_got(tmp_path, capsys):
    from rig.cli import main

    assert main(["simulate", "--out", str(tmp_path / "s"), "--points", "6", "--step", "160", "--binning", "4",
                 "--no-dng"]) == 0
    capsys.readouterr()
    assert main(["locate", str(tmp_path / "s")]) == 0
    captured = capsys.readouterr()
    images = [line.split(":")[0] for line in captured.out.splitlines() if not line.startswith("  ")]
    assert images == ["VLP_6_1.tiff", "VLP_6_2.tiff", "VLP_6_3.tiff"]
    assert captured.err == "3 of 3 images located\n"          # the lines are its progress; no bar's debris
    assert main(["locate", "--json", str(tmp_path / "s")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("locate: 1/3 images, ") and err[-1].startswith("locate: 3/3 images, ")


def test_label_says_how_far_it_has_got(tmp_path, capsys):
    from rig.cli import main

    assert main(["simulate", "--out", str(tmp_path / "s"), "--points", "6", "--step", "160", "--binning", "4",
                 "--no-dng"]) == 0
    capsys.readouterr()
    assert main(["label", str(tmp_path / "s"), "--out", str(tmp_path / "ds"), "--no-flips"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("label: 1/3 images, ") and err[0].endswith(" left")
    assert err[-1].startswith("label: 3/3 images, ")
