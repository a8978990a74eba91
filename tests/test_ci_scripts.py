"""The CI helpers: scripts/check_junit.py (fails a NAVSIM run whose tests were all skipped) and the usage of
scripts/setup_navsim_env.sh (building the environments themselves is `make test-navsim`)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import check_junit  # noqa: E402

SKIP_NAVSIM = "<skipped message=\"NAVSIM / nuplan-devkit not importable (No module named 'navsim'); see docs\"/>"


def _report(tmp_path: Path, *cases: str) -> str:
    body = "".join(f'<testcase classname="t" name="c{i}">{c}</testcase>' for i, c in enumerate(cases))
    path = tmp_path / "junit.xml"
    path.write_text(f'<?xml version="1.0"?><testsuites><testsuite name="pytest">{body}</testsuite></testsuites>')
    return str(path)


@pytest.mark.parametrize(
    ("cases", "rc"),
    [
        (("", "", '<skipped message="needs a GPU"/>'), 0),
        (("", '<failure message="boom"/>'), 1),
        (("", '<error message="fixture"/>'), 1),
        (('<skipped message="needs a GPU"/>',), 1),  # nothing passed
        (("", SKIP_NAVSIM), 1),  # NAVSIM missing for some tests
    ],
)
def test_check_junit(tmp_path, capsys, cases, rc):
    assert check_junit.main([_report(tmp_path, *cases), "--label", "navsim-main"]) == rc
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("navsim-main: ") and " passed, " in first and first.endswith(" skipped")


def test_setup_navsim_env_usage(tmp_path):
    script = ROOT / "scripts" / "setup_navsim_env.sh"
    for args in ([], ["nope", str(tmp_path / "venv")]):
        res = subprocess.run(["bash", str(script), *args], capture_output=True, text=True)
        assert res.returncode == 2
        assert "setup_navsim_env.sh VARIANT VENV_DIR [SRC_DIR]" in res.stderr
    assert not (tmp_path / "venv").exists()
