"""The lockstep run as a whole: deterministic, agreeing with the designer, written to disk."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from designer.cli import main as exo
from hil.build import build_sil
from hil.design_file import load_design
from hil.lockstep import Lockstep, Scenario
from hil.run import SilOptions, run_sil
from hil.sil_lib import SilFirmware
from hil.testing import fixture_path


@pytest.fixture(scope="module")
def fixture(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("sil_lockstep")
    path = fixture_path(tmp / "design.json")
    return path, build_sil(path, tmp)


def _trace(path: Path, build, **scenario):
    design = load_design(path)
    fw = SilFirmware(build.library, design.n_x, design.n_u)
    try:
        runner = Lockstep(design, fw, Scenario(**scenario))
        return runner.run(), runner
    finally:
        fw.close()


def test_a_run_is_a_function_of_design_scenario_and_seed(fixture) -> None:
    path, build = fixture
    a, ra = _trace(path, build, duration_s=1.0, noise_std_m=3e-5, seed=4)
    b, rb = _trace(path, build, duration_s=1.0, noise_std_m=3e-5, seed=4)
    c, _ = _trace(path, build, duration_s=1.0, noise_std_m=3e-5, seed=5)
    for name in ("x", "adc", "x_hat", "u", "force", "duty", "direction", "micros"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert b"".join(ra.uart_log) == b"".join(rb.uart_log)
    assert not np.array_equal(a.adc, c.adc)
    # the firmware clock is the tick count, never the wall clock
    np.testing.assert_array_equal(a.micros, (np.arange(1, 501) * 2000).astype(np.uint32))


def test_sil_agrees_with_the_designers_sampled_loop_within_the_derived_bound(fixture) -> None:
    path, build = fixture
    result = run_sil(path, None, SilOptions(duration_s=20.0, amplitude="linear"), build)
    comp, checks = result.report["comparison"], result.report["checks"]
    assert not result.dev.saturated
    assert checks["deviation_within_bound"] == {"applies": True, "ok": True}
    assert 0 < result.dev.ratio <= 1.0
    # the SIL is not the reference: quantisation leaves a visible, bounded difference
    assert comp["max_position_m"] > 1e-7
    rep = result.report["replay"]
    assert checks["firmware_arithmetic_within_rounding"]["ok"]
    # the PWM truncation reaches most of its one-count bound: the model is the firmware's
    assert 0.5 * rep["bound_force_n"] < rep["max_force_n"] <= rep["bound_force_n"]


def test_an_uncompensated_offset_would_break_the_agreement(fixture) -> None:
    """The check can fail: model the bridge without the firmware's offset compensation."""
    path, build = fixture
    result = run_sil(path, None, SilOptions(duration_s=4.0, amplitude="linear"), build)
    design = result.design
    trace = result.trace
    wrong = trace.force - np.sign(trace.force) * abs(design.force_offset)
    from hil.compare import replay

    ok = replay(design, trace, build.fmt, trace.t.shape[0])
    trace.force[:] = wrong
    bad = replay(design, trace, build.fmt, trace.t.shape[0])
    assert ok.ok and not bad.ok


def test_exo_sil_writes_traces_report_and_plot(fixture, tmp_path: Path, capsys) -> None:
    path, build = fixture
    out = tmp_path / "run"
    code = exo(["sil", str(path), "--duration", "1", "--amplitude", "linear", "--out", str(out),
                "--library", str(build.library), "--seed", "2", "--noise", "1e-5"])
    assert code == 0, capsys.readouterr()
    names = sorted(p.name for p in out.iterdir())
    assert names == ["sil_plot.png", "sil_report.json", "sil_trace.csv", "sil_trace.npz"]
    with (out / "sil_trace.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert len(rows) == 1 + 500
    header = rows[0]
    for col in ("tick", "t_s", "period", "flags", "x0", "xhat31", "u7_N", "force0_N", "p_norm"):
        assert col in header
    npz = np.load(out / "sil_trace.npz")
    assert npz["x"].shape == (500, 32) and npz["x_hat_raw"].dtype == np.int16
    report = json.loads((out / "sil_report.json").read_text())
    assert report["seed"] == 2 and report["ticks"] == 500
    assert (out / "sil_plot.png").read_bytes()[:4] == b"\x89PNG"
    assert "largest deviation" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--duration", "-1"], "--duration must be positive"),
        (["--fault", "melt@1"], "KIND@SECONDS"),
        (["--fault", "out_of_range@0.5:99"], "channel must be 0..15"),
        (["--fault", "watchdog@9"], "outside the run"),
        (["--amplitude", "loud"], "--amplitude"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(
    fixture, tmp_path: Path, capsys, argv: list[str], message: str
) -> None:
    path, build = fixture
    out = tmp_path / "run"
    # the later --duration wins, so one command line serves every case
    code = exo(["sil", str(path), "--duration", "1", "--out", str(out), "--library",
                str(build.library), *argv])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_a_missing_design_file_exits_2(tmp_path: Path, capsys) -> None:
    assert exo(["sil", str(tmp_path / "nope.json"), "--out", str(tmp_path / "o")]) == 2
    assert "no such design file" in capsys.readouterr().err


def test_a_failing_writer_leaves_no_partial_output(tmp_path: Path) -> None:
    from hil.trace_io import atomic_outputs

    def good(p: Path) -> None:
        p.write_text("complete")

    def bad(p: Path) -> None:
        p.write_text("half")
        raise OSError("disk full")

    out = tmp_path / "run"
    with pytest.raises(OSError, match="disk full"):
        atomic_outputs(out, {"a.csv": good, "b.npz": bad})
    assert list(out.iterdir()) == []
    assert atomic_outputs(out, {"a.csv": good})[0].read_text() == "complete"


def test_period_rotation_switches_the_driven_esas_and_the_disturbed_channels(
    tmp_path: Path,
) -> None:
    from firmware.design_io import canonical_hash
    from firmware.testing import fixture_design, write_fixture

    gammas = [[1] * 8, [1, 0, 1, 0, 1, 0, 1, 1]]
    doc = fixture_design(gammas=gammas)
    doc["schedule"]["dwell_s"] = [0.5, 0.5]
    doc["hash"] = canonical_hash(doc)
    path = write_fixture(tmp_path / "design.json", doc)
    build = build_sil(path, tmp_path)
    # a disturbance small enough to stay in the ADC window: the firmware rotates only while
    # it runs, not in the safe state
    design = dataclasses.replace(load_design(path), disturbance_amplitude=0.02)
    fw = SilFirmware(build.library, design.n_x, design.n_u)
    try:
        runner = Lockstep(design, fw, Scenario(duration_s=1.2))
        masks = []
        runner.boot()
        for _ in range(runner.n_ticks):
            runner.step()
            masks.append(runner.plant.weights != 0)
        trace = runner.trace()
    finally:
        fw.close()
    # the state after tick k names the period of tick k + 1 (the firmware rotates last)
    used = np.concatenate([[0], trace.period[:-1]])
    assert list(np.flatnonzero(np.diff(used.astype(int))) + 1) == [250, 500]
    off = ~np.asarray(gammas[1], dtype=bool)
    in_p1 = used == 1
    assert np.all(trace.force[in_p1][:, off] == 0.0)
    assert np.all(np.abs(trace.force[~in_p1][:, off]).max(axis=1) > 0)
    masks = np.asarray(masks)
    assert np.array_equal(masks[in_p1], np.tile(~off, (int(in_p1.sum()), 1)))
    assert np.all(masks[~in_p1])
