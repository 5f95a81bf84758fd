"""`make lint` (tools/lint_baseline.py): a ruff or mypy finding the baseline lacks fails with its
name, a fixed one is told, and the baseline grows only when told to."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MUTABLE_DEFAULT = "def shots(angles=[]):\n    return angles\n"
WRONG_RETURN = "def count() -> int:\n    return 'three'\n"


def _tool(tree: Path, monkeypatch):
    spec = importlib.util.spec_from_file_location("lint_baseline", REPO / "tools" / "lint_baseline.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    monkeypatch.setattr(tool, "ROOT", tree)
    monkeypatch.setattr(tool, "BASELINE", tree / "tools" / "lint-baseline.txt")
    return tool


@pytest.mark.slow      # mypy, seconds
def test_new_findings_fail_by_name_and_fixed_ones_ask_for_a_smaller_baseline(tmp_path, monkeypatch, capsys):
    shutil.copy(REPO / "pyproject.toml", tmp_path)        # the project's own ruff and mypy settings
    (tmp_path / "tools").mkdir()
    (tmp_path / "rig").mkdir()
    (tmp_path / "rig" / "__init__.py").write_text('"""A package."""\n')
    (tmp_path / "rig" / "old.py").write_text(MUTABLE_DEFAULT + WRONG_RETURN)
    tool = _tool(tmp_path, monkeypatch)

    assert tool.main(["update"]) == 1                   # the first baseline is taken only when told
    assert tool.main(["update", "--accept-new"]) == 0
    assert tool.main(["check"]) == 0
    assert "no new findings" in capsys.readouterr().out

    (tmp_path / "rig" / "new.py").write_text(MUTABLE_DEFAULT + WRONG_RETURN)
    assert tool.main(["check"]) == 1
    err = capsys.readouterr().err
    assert "2 new finding(s)" in err and "ruff rig/new.py: B006" in err
    assert 'mypy rig/new.py: Incompatible return value type (got "str", expected "int")' in err
    assert "rig/old.py" not in err
    assert tool.main(["update"]) == 1 and "would grow by 2" in capsys.readouterr().err

    (tmp_path / "rig" / "new.py").unlink()
    (tmp_path / "rig" / "old.py").write_text("\n\n" + WRONG_RETURN)    # moved down, one fixed
    assert tool.main(["check"]) == 0
    out = capsys.readouterr().out
    assert "1 finding(s) of the baseline are fixed: shrink it with `make lint-baseline`" in out
    assert "mypy rig/old.py  1" in out
    assert tool.main(["update"]) == 0
    lines = [line for line in (tmp_path / "tools" / "lint-baseline.txt").read_text().splitlines()
             if not line.startswith("#")]
    assert lines == ['mypy rig/old.py: Incompatible return value type (got "str", expected "int")  [return-value]']


def test_a_linter_that_cannot_run_is_a_failure_not_a_clean_pass(tmp_path, monkeypatch, capsys):
    (tmp_path / "pyproject.toml").write_text("[tool.ruff.lint]\nselect = [\"NOT-A-RULE\"]\n")
    tool = _tool(tmp_path, monkeypatch)
    assert tool.main(["check"]) == 2
    assert "lint: ruff check --output-format json --no-cache . failed" in capsys.readouterr().err


@pytest.mark.slow      # mypy, seconds
def test_a_clean_folder_takes_no_finding_into_the_baseline(tmp_path, monkeypatch, capsys):
    shutil.copy(REPO / "pyproject.toml", tmp_path)
    (tmp_path / "tools").mkdir()
    (tmp_path / "rig" / "model").mkdir(parents=True)
    (tmp_path / "rig" / "__init__.py").write_text('"""A package."""\n')
    (tmp_path / "rig" / "model" / "__init__.py").write_text(WRONG_RETURN)
    tool = _tool(tmp_path, monkeypatch)
    assert tool.main(["update", "--accept-new"]) == 1
    assert "must stay clean" in capsys.readouterr().err
    (tmp_path / "tools" / "lint-baseline.txt").write_text(   # written by hand: still refused
        'mypy rig/model/__init__.py: Incompatible return value type (got "str", expected "int")  [return-value]\n')
    assert tool.main(["check"]) == 1
    assert "1 new finding(s)" in capsys.readouterr().err
