"""``vhr dome ...`` in-process through vhr.cli.main, on the fake device's virtual clock."""

from __future__ import annotations

import subprocess
import sys

import pytest

from vhr.cli import main


@pytest.fixture(autouse=True)
def virtual_fake(monkeypatch):
    monkeypatch.setenv("VHR_DOME_CLOCK", "virtual")
    monkeypatch.delenv("VHR_DOME", raising=False)


def test_olat_issue_command_runs_exactly(capsys):
    rc = main(["dome", "olat", "--fake", "--stage", "ndt-931", "--conditions", "41", "--hz", "72",
               "--exposure-ms", "2", "-q"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "uploaded 41 slots + 41 steps in 4441 reports" in out
    assert "state=DONE step=41/41 frame=41" in out
    assert "schedule: 41/41 frames exact, 0 straddling" in out


def test_env_var_selects_the_fake_and_flat_blue_runs(monkeypatch, capsys):
    monkeypatch.setenv("VHR_DOME", "fake")
    assert main(["dome", "flat", "--color", "blue", "--frames", "24"]) == 0
    out = capsys.readouterr().out
    assert "flat-blue" in out and "frame=24" in out and "24/24 frames exact" in out


def test_even_subset_on_another_stage(capsys):
    assert main(["dome", "olat", "--fake", "--stage", "ls-156", "--conditions", "12"]) == 0
    assert "12/12 frames exact" in capsys.readouterr().out


@pytest.mark.parametrize("leaf, expect", [
    ("info", "leds=931 channels=3 slots=256"), ("status", "state=IDLE"), ("list", "serial=FAKE0001"),
    ("stop", "state=IDLE"),
])
def test_info_status_list_with_fake(leaf, expect, capsys):
    assert main(["dome", leaf, "--fake"]) == 0
    assert expect in capsys.readouterr().out


@pytest.mark.parametrize("argv, param", [
    (["flat", "--color", "pink"], "'color'"),
    (["olat", "--conditions", "0"], "'conditions'"),
    (["olat", "--stage", "nope"], "'--stage'"),
    (["olat", "--hz", "400"], "'exposure_ms'"),
    (["olat", "--exposure-ms", "-1"], "'exposure_ms'"),
    (["flat", "--level", "2"], "'level'"),
    (["info", "--timeout-ms", "0"], "'--timeout-ms'"),
])
def test_bad_input_exits_2_naming_the_parameter(argv, param, capsys):
    assert main(["dome", argv[0], "--fake", *argv[1:]]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("vhr dome: error:") and param in err and "\n" not in err


def test_no_device_exits_1_with_one_line(capsys):
    pytest.importorskip("hid")
    assert main(["dome", "info", "--serial", "NO-SUCH-DOME"]) == 1
    err = capsys.readouterr().err.strip()
    assert "no dome controller" in err and "\n" not in err


def test_importing_vhr_hardware_does_not_import_hid():
    code = ("import sys, vhr.hardware, vhr.hardware.transport, vhr.commands.dome, vhr.hardware.bridge; "
            "assert 'hid' not in sys.modules, 'hid imported at import time'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
