"""Tests of the core CLI: in-process runs, report and CSV files, scenarios, validate, exit codes."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from abs_sitl.cli import Env, main

REPORT_FIELDS = ("scenario", "controller", "stop_distance_m", "stop_time_s",
                 "ideal_stop_distance_m", "distance_efficiency", "friction_efficiency",
                 "slip_rms_error", "slip_max_error", "events", "checks", "passed")
CSV_COLUMNS = ("t_s", "speed_mps", "wheel_speed_radps", "slip", "slip_opt", "mu", "mu_max",
               "torque_cmd_nm", "torque_applied_nm", "eso_x1", "eso_x2", "surface")
PAPER_CASES = ("dry", "snow", "torque_step", "wet_switch", "param_bias")

BAD_SCENARIO = "name: bad\nrunway: dry\naircraft:\n  mass_kg: -3\n"


def run_cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), Env(out, err))
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory) -> dict[str, tuple[int, str, str, Path]]:
    """dry and torque_step through the CLI, once for the module."""
    runs = {}
    for name in ("dry", "torque_step"):
        out_dir = tmp_path_factory.mktemp(f"cli_{name}")
        code, out, err = run_cli("--scenario", name, "--in-process", "--out", str(out_dir))
        runs[name] = (code, out, err, out_dir)
    return runs


@pytest.mark.parametrize("name", ["dry", "torque_step"])
def test_in_process_run_passes_and_writes_the_report(name: str, cli_runs) -> None:
    code, out, err, out_dir = cli_runs[name]
    assert code == 0, err
    assert err == ""
    assert "PASSED" in out
    report = json.loads((out_dir / f"{name}.report.json").read_text(encoding="utf-8"))
    for field in REPORT_FIELDS:
        assert field in report, field
    assert report["scenario"] == name
    assert report["controller"] == "eso_ismc"
    assert report["passed"] is True
    assert 0 < report["ideal_stop_distance_m"] < report["stop_distance_m"]
    assert report["distance_efficiency"] == pytest.approx(
        report["ideal_stop_distance_m"] / report["stop_distance_m"], rel=1e-12)
    assert 0 < report["friction_efficiency"] <= 1
    assert 0 <= report["slip_rms_error"] <= report["slip_max_error"]
    assert report["checks"]
    for check in report["checks"]:
        assert set(check) == {"name", "limit", "value", "passed"}
        assert check["passed"] is True
    assert [c["name"] for c in report["checks"]][0] == "stopped"
    events = report["events"]
    assert len(events) == (1 if name == "torque_step" else 0)
    for ev in events:
        assert {"peak_slip_error", "recovery_time_s"} <= set(ev)
        assert 0 <= ev["recovery_time_s"] <= 0.3


@pytest.mark.parametrize("name", ["dry", "torque_step"])
def test_in_process_run_writes_a_readable_csv(name: str, cli_runs) -> None:
    _, _, _, out_dir = cli_runs[name]
    path = out_dir / f"{name}.csv"
    with open(path, encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    for col in CSV_COLUMNS:
        assert col in header, col
    report = json.loads((out_dir / f"{name}.report.json").read_text(encoding="utf-8"))
    assert len(body) == report["frames"]  # one row per control frame
    assert all(len(r) == len(header) for r in body)
    data = np.genfromtxt(path, delimiter=",", names=True)
    assert data.dtype.names == tuple(header)
    t, v, x = data["t_s"], data["speed_mps"], data["distance_m"]
    np.testing.assert_allclose(t, np.arange(len(t)) * 1e-3, rtol=0, atol=1e-9)
    # The stop distance, interpolated from the CSV alone, is the report's.
    k = int(np.flatnonzero(v < 1.0)[0])
    frac = (v[k - 1] - 1.0) / (v[k - 1] - v[k])
    assert x[k - 1] + frac * (x[k] - x[k - 1]) == pytest.approx(report["stop_distance_m"],
                                                                 rel=1e-6)
    for col in CSV_COLUMNS:
        assert np.all(np.isfinite(data[col])), col


def test_failed_check_exits_1(tmp_path: Path) -> None:
    code, out, _ = run_cli("--scenario", "param_bias", "--in-process", "--controller", "ismc",
                           "--out", str(tmp_path))
    assert code == 1
    assert "FAILED" in out
    report = json.loads((tmp_path / "param_bias.report.json").read_text(encoding="utf-8"))
    assert report["controller"] == "ismc"
    assert report["passed"] is False


def test_bad_scenario_exits_2_and_writes_nothing(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(BAD_SCENARIO, encoding="utf-8")
    out_dir = tmp_path / "out"
    code, out, err = run_cli("--scenario", str(bad), "--in-process", "--out", str(out_dir))
    assert code == 2
    assert out == ""
    assert f"{bad}:4:" in err and "aircraft.mass_kg" in err
    assert not out_dir.exists() or not any(out_dir.iterdir())


def test_bad_argument_exits_2(tmp_path: Path) -> None:
    code, _, err = run_cli("--scenario", "dry", "--in-process", "--controller", "pid",
                           "--out", str(tmp_path))
    assert code == 2
    assert "pid" in err
    assert not any(tmp_path.iterdir())


def test_scenarios_lists_the_five() -> None:
    code, out, err = run_cli("scenarios")
    assert code == 0, err
    names = [line.split()[0] for line in out.splitlines() if line.strip()]
    assert sorted(names) == sorted(PAPER_CASES)


def test_validate(tmp_path: Path) -> None:
    code, out, _ = run_cli("validate", "torque_step")
    assert code == 0
    assert "ok" in out
    bad = tmp_path / "bad.yaml"
    bad.write_text(BAD_SCENARIO, encoding="utf-8")
    code, out, err = run_cli("validate", str(bad))
    assert code == 2
    assert f"{bad}:4:" in err


def test_module_entry_point_in_a_subprocess(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "abs_sitl", "--scenario", "dry", "--in-process", "--quiet",
         "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "dry.report.json").is_file()
    assert (tmp_path / "dry.csv").is_file()
