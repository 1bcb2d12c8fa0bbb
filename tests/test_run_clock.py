"""vhr.io.run_clock: an evaluation's wall time over the invocations that resume it."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time

import pytest

from vhr.io import results as R
from vhr.io.run_clock import RunClock


def test_invocations_add_up_and_the_section_says_how_many(tmp_path, monkeypatch):
    page = tmp_path / "results.md"
    monkeypatch.setenv("VHR_RESULTS_MD", str(page))
    ledger = tmp_path / "work" / "clock.json"
    with RunClock(ledger) as first:
        time.sleep(0.2)
    assert first.total_s == pytest.approx(first.seconds) and len(first.invocations) == 1
    with RunClock(ledger) as second:
        time.sleep(0.1)
        rec = R.write_results("x", tmp_path / "o", command="vhr x evaluate", split="s", table=[{"a": 1}],
                              summary={"k": 1.0}, clock=second)
    runs = rec["invocations"]
    assert len(runs) == 2 and runs[0]["seconds"] >= 0.2 and runs[1]["seconds"] >= 0.1
    assert rec["seconds"] == pytest.approx(runs[0]["seconds"] + runs[1]["seconds"])
    assert rec["seconds"] < second.total_s  # the ledger's last write came after the report's
    text = page.read_text()
    assert f"- took {rec['seconds']:.0f} s in 2 invocations" in text and "it resumes from its work folder" in text
    assert len(json.loads(ledger.read_text())["invocations"]) == 2


def test_one_invocation_reads_as_before(tmp_path, monkeypatch):
    page = tmp_path / "results.md"
    monkeypatch.setenv("VHR_RESULTS_MD", str(page))
    with RunClock(tmp_path / "clock.json") as clock:
        rec = R.write_results("x", tmp_path / "o", command="c", split="s", table=[], summary={"k": 1}, clock=clock)
    assert len(rec["invocations"]) == 1 and "invocations" not in page.read_text()
    assert f"- took {rec['seconds']:.0f} s\n" in page.read_text()


def test_a_killed_run_keeps_its_time(tmp_path):
    """SIGKILL gives no chance to clean up: the periodic rewrite keeps all but the last interval."""
    ledger = tmp_path / "clock.json"
    code = ("import time, sys; from vhr.io.run_clock import RunClock; "
            f"c = RunClock({str(ledger)!r}, interval_s=0.05).start(); print('started', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        assert proc.stdout.readline().strip() == "started"
        time.sleep(1.0)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    clock = RunClock(ledger).start()
    clock.stop()
    killed = clock.invocations[0].seconds
    assert len(clock.invocations) == 2 and 0.8 <= killed <= 5.0


def test_an_unreadable_ledger_starts_afresh(tmp_path, caplog):
    ledger = tmp_path / "clock.json"
    ledger.write_text('{"invocations": [{"started": "x"')
    with caplog.at_level(logging.WARNING, logger="vhr.io"):
        clock = RunClock(ledger).start()
        clock.stop()
    assert len(clock.invocations) == 1 and "unreadable" in caplog.text
    assert (tmp_path / "clock.json.unreadable").read_text() == '{"invocations": [{"started": "x"'   # kept
    assert len(json.loads(ledger.read_text())["invocations"]) == 1


def test_bad_interval_and_double_start(tmp_path):
    with pytest.raises(ValueError, match="interval_s"):
        RunClock(tmp_path / "c.json", interval_s=0)
    clock = RunClock(tmp_path / "c.json").start()
    try:
        with pytest.raises(RuntimeError, match="already started"):
            clock.start()
    finally:
        clock.stop()


def test_read_ledger_leaves_a_bad_one_alone(tmp_path):
    from vhr.io.run_clock import read_ledger

    assert read_ledger(tmp_path / "none.json") == []
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert read_ledger(bad) == [] and bad.read_text() == "{"
    clock = RunClock(tmp_path / "c.json").start()
    clock.stop()
    (e,) = read_ledger(tmp_path / "c.json")
    assert e.seconds >= 0 and e.started

