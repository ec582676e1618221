"""The PALP firmware, built with avr-gcc and run on an emulated ATmega2560 (simavr) with an
emulated NSE5310, read by palpate through the board's pseudo-terminal exactly as it
reads /dev/ttyACM0.

The tip follows palpate's simulated physics (``PalpModel``: the pole-pair
non-linearity, 12.9 um of noise, the 12 mm stop); reading ``k`` of the signal is what
the sensor answers to the firmware's ``k``-th I2C read, i.e. sample ``seq == k``.

Each test runs the emulator in real time; the end-to-end ones take 10-12 s each.
"""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

from palpate.errors import ProbeError, ProbeLost
from palpate.probe.calibration import Calibration
from palpate.probe.chain import SignalChain
from palpate.probe.device import ProbeSample
from palpate.probe.flags import EXCLUDED, SampleFlag
from palpate.probe.frames import Frame, out_of_field, sensor_fault
from palpate.probe.sensor import PalpSensor
from palpate.probe.serial_probe import SerialProbe
from palpate.probe.simulated import PalpModel, reference_calibration
from palpate.probe.spec import NOISE_SIGMA_M
from palpate.probe.upload import FirmwareLink, calibration_words, record_crc
from tests.firmware.board import BAUD, Board, Build, write_signal

RATE = 300.0
MODEL = PalpModel()
#: Host-side silence limit, seconds: generous, so that a loaded machine pausing the
#: emulator is not mistaken for a fault (the faults tested here are not silences).
SILENCE_S = 2.0


def _rest_then_sweep(n: int, *, rest_s: float, top_m: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """True deflection (metres) and the raw counts of ``n`` readings: at rest for
    ``rest_s`` (the host connects meanwhile: its unwrap starts with the tip at rest), then
    up to ``top_m`` and back down, as a raised cosine."""
    t = np.arange(n) / RATE
    span = n / RATE - rest_s
    ph = np.clip((t - rest_s) / span, 0.0, 1.0)
    d = top_m * 0.5 * (1 - np.cos(2 * np.pi * ph))
    counts = MODEL.raw_counts(d, np.random.default_rng(seed))
    return d, counts


def _read_frames(probe: SerialProbe, last_seq: int, timeout_s: float) -> list[ProbeSample]:
    """The samples read until one has ``seq >= last_seq``."""
    got: list[ProbeSample] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = probe.read(timeout=1.0)
        got += list(r.samples())
        if got and got[-1].seq >= last_seq:
            return got
    raise AssertionError(f"only {len(got)} samples (last seq {got[-1].seq if got else None}) in {timeout_s} s")


def test_build_prints_size_and_interrupt_margin(firmware_build: Build) -> None:
    log = firmware_build.log
    prog = re.search(r"Program:\s+(\d+) bytes", log)
    data = re.search(r"Data:\s+(\d+) bytes", log)
    worst = re.search(r"worst case (\d+) cycles .* margin ([\d.]+) %", log)
    assert prog and data and worst, log
    flash, ram, cycles, margin = int(prog[1]), int(data[1]), int(worst[1]), float(worst[2])
    print(f"\nfirmware: {flash} bytes flash, {ram} bytes RAM; worst-case sampling interrupt "
          f"{cycles} cycles ({cycles / 16:.0f} us), margin {margin:.1f} % of 3333 us")
    assert flash < 256 * 1024 and ram < 8 * 1024
    assert cycles < 53333 / 2  # the interrupt, a hung bus included, needs under half the period
    assert "sequence gaps: 0" in log


@pytest.mark.long
def test_raw_mode_recovers_the_deflection_at_300_hz_without_losing_a_frame(firmware_build: Build, tmp_path: Path) -> None:
    n = int(11.5 * RATE)
    truth, counts = _rest_then_sweep(n, rest_s=1.5, top_m=11.5e-3, seed=1)
    sig = write_signal(tmp_path / "signal.txt", counts)
    cal = reference_calibration(MODEL)
    with Board(firmware_build, tmp_path, signal=sig) as board:
        with SerialProbe(board.url, calibration=cal, baudrate=BAUD, silence_timeout_s=SILENCE_S) as probe:
            got = _read_frames(probe, n - 1, timeout_s=40)
            stats = probe.stats
            first = got[0].seq
        report = board.stop()
    got = [s for s in got if s.seq < n]   # past the signal's end the reading repeats
    seq = np.array([s.seq for s in got])
    t_s = np.array([s.t_s for s in got])
    defl = np.array([s.deflection_m for s in got])
    flags = np.array([s.flags for s in got])
    # No frame lost over >= 10 s of device time, at 250000 baud, on either side.
    assert np.all(np.diff(seq) == 1), np.flatnonzero(np.diff(seq) != 1)
    assert stats.gaps == 0 and stats.missing == 0, stats
    # Only what attaching to a running stream costs: the partial line in flight and
    # the samples before the banner; never a damaged frame.
    assert set(stats.rejected_frames) <= {"garbage", "before_handshake"}, stats.rejected_frames
    assert stats.rejected_frames.get("garbage", 0) <= 1
    assert report["seq_gaps"] == 0 and not report["crashed"]
    span_s = t_s[-1] - t_s[0]
    assert span_s >= 10.0
    rate = (len(t_s) - 1) / span_s
    assert abs(rate - RATE) / RATE < 0.01, rate
    # and independently of the firmware's own timestamps: the emulator's clock at each
    # sensor read (CPU cycles between reads)
    assert abs(report["read_rate_hz"] - RATE) / RATE < 0.01, report
    # The known deflection, through the chain: the host's 50-sample average against
    # the average of the true deflection over the same 50 readings.
    true_avg = np.convolve(truth, np.ones(50) / 50)[: len(truth)]
    ok = ((flags & EXCLUDED) == 0) & ((flags & SampleFlag.FILTER_WARMUP) == 0)
    err = defl[ok] - true_avg[seq[ok]]
    rms, worst = float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))
    print(f"\nraw mode: {len(seq)} frames from seq {first}, {span_s:.2f} s of device time, "
          f"{rate:.4f} Hz, 0 lost; deflection error {rms * 1e6:.2f} um RMS, {worst * 1e6:.2f} um max "
          f"over 0-{truth.max() * 1e3:.1f} mm (3 sigma = {3 * NOISE_SIGMA_M * 1e6:.1f} um); "
          f"emulator read rate {report['read_rate_hz']:.4f} Hz")
    assert ok.sum() > 0.95 * len(seq)
    assert worst < 3 * NOISE_SIGMA_M
    assert rms < 3 * NOISE_SIGMA_M / math.sqrt(50)


@pytest.mark.long
def test_chain_mode_equals_palpates_chain_within_1_um(firmware_build: Build, tmp_path: Path) -> None:
    n = int(12 * RATE)
    truth, counts = _rest_then_sweep(n, rest_s=1.5, top_m=12.0e-3, seed=2)  # up to the hard stop
    sig = write_signal(tmp_path / "signal.txt", counts)
    cal = reference_calibration(MODEL)
    chain_frames: list[tuple[Frame, float, int]] = []
    with Board(firmware_build, tmp_path, signal=sig) as board:
        with FirmwareLink(board.pty, timeout_s=3.0) as link:
            link.upload(cal)
            link.parser.on_chain_value = lambda f, d, cf: chain_frames.append((f, d, cf))
            assert link.set_mode("chain") == "chain"   # the tip is still at rest
            deadline = time.monotonic() + 30
            while (not chain_frames or chain_frames[-1][0].seq < n - 1) and time.monotonic() < deadline:
                link._pump()
            stat = link.stat()
        report = board.stop()
    chain_frames = [c for c in chain_frames if c[0].seq < n]
    seq = np.array([f.seq for f, _, _ in chain_frames])
    assert len(seq) > 10 * RATE and np.all(np.diff(seq) == 1)
    assert stat["dropped_frames"] == 0 and report["seq_gaps"] == 0
    dev_um = np.array([d for _, d, _ in chain_frames])
    cflags = np.array([c for _, _, c in chain_frames])
    raw = np.array([f.raw_count for f, _, _ in chain_frames])
    status = np.array([f.status for f, _, _ in chain_frames])
    assert np.array_equal(raw, counts[seq])
    # palpate's chain on the same counts, from the same start (the device reset its
    # chain on the mode switch, at the first chain-mode sample).
    valid = np.array([not (out_of_field(int(s)) or sensor_fault(int(s))) for s in status])
    host = SignalChain(cal).process(raw, valid=valid)
    host_um = host.deflection_m * 1e6
    assert np.array_equal(np.isnan(dev_um), np.isnan(host_um))
    both = ~np.isnan(dev_um)
    diff = np.abs(dev_um[both] - host_um[both])
    sat_dev = (cflags & 0x10) != 0
    sat_host = (host.flags & SampleFlag.SATURATED) != 0
    print(f"\nchain mode: {len(seq)} samples over 0-{np.nanmax(dev_um) / 1e3:.2f} mm, max |device - "
          f"palpate| {diff.max():.4f} um, RMS {np.sqrt(np.mean(diff**2)):.4f} um; "
          f"{int(sat_dev.sum())} saturated; worst sampling interrupt {report['isr_max_cycles']} cycles")
    assert both.sum() > 0.95 * len(seq)
    assert np.nanmax(dev_um) > 11.9e3  # the whole 12 mm range was covered, up to the stop
    assert diff.max() < 1.0
    assert sat_dev.any() and np.array_equal(sat_dev, sat_host)


def test_sensor_status_bits_and_i2c_faults_reach_palpate_as_flags(firmware_build: Build, tmp_path: Path) -> None:
    n = 1200
    counts = MODEL.raw_counts(np.full(n, 0.3e-3), np.random.default_rng(3))
    status = np.full(n, 0x01)
    cases = {900: 0x05, 905: 0x19, 910: 0x03, 925: 0x09}   # LIN, MagINC+MagDEC, COF, MagINC only
    for k, v in cases.items():
        status[k] = v
    faults = {915: "nack", 920: "hang", 930: "badparity"}
    sig = write_signal(tmp_path / "signal.txt", counts, status, faults)
    with Board(firmware_build, tmp_path, signal=sig) as board:
        with SerialProbe(f"{board.url}?baudrate={BAUD}", calibration=reference_calibration(MODEL), silence_timeout_s=SILENCE_S) as probe:
            assert probe.baudrate == BAUD
            got = _read_frames(probe, 950, timeout_s=20)
        report = board.stop()
    by_seq = {s.seq: s for s in got}
    assert min(by_seq) < 900, "the host connected too late"
    expect_status = {900: 0x05, 905: 0x19, 910: 0x03, 925: 0x09, 915: 0x40, 920: 0x40, 930: 0x21}
    for k, st in expect_status.items():
        assert by_seq[k].status == st, (k, hex(by_seq[k].status))
    for k in (900, 905):
        assert by_seq[k].flags & SampleFlag.OUT_OF_FIELD
    for k in (910, 915, 920, 930):
        assert by_seq[k].flags & SampleFlag.SENSOR_FAULT, (k, by_seq[k].flags)
        assert math.isnan(by_seq[k].deflection_m)
    assert not by_seq[925].flags & EXCLUDED
    assert by_seq[915].raw_count == by_seq[914].raw_count   # no reading: the last one repeats
    assert report["i2c_nack"] == 1 and report["i2c_hang"] == 1
    print(f"\nworst sampling interrupt with a hung bus: {report['isr_max_fault_cycles']} cycles")


@pytest.mark.parametrize(("fault", "match"), [("hang", "SENSOR_FAULT"),
                                              pytest.param("nack", "SENSOR_FAULT", marks=pytest.mark.long),
                                              pytest.param("05", "invalid", marks=pytest.mark.long)])
def test_a_failing_sensor_ends_the_slide_in_the_safe_stop(firmware_build: Build, tmp_path: Path, fault: str, match: str) -> None:
    from palpate.robot import PalpationController, SafetyLimits
    from tests.robot.test_safety import assert_no_motion_after_fault
    from tests.robot.world import H, W, make_world

    n = 20 * 300
    t = np.arange(n) / RATE
    press = 1e-3 + 20e-6 * np.sin(2 * np.pi * 1.7 * t)   # in contact, moving a little
    sig = write_signal(tmp_path / "signal.txt", MODEL.raw_counts(press, np.random.default_rng(4)))
    trigger = tmp_path / "fault"
    w = make_world()
    with Board(firmware_build, tmp_path, signal=sig, extra=["--fault-when", str(trigger)]) as board:
        with SerialProbe(board.url, calibration=reference_calibration(MODEL), baudrate=BAUD, silence_timeout_s=SILENCE_S) as probe:
            sensor = PalpSensor(probe, clock=w.robot.now, silence_timeout_s=SILENCE_S)
            ctrl = PalpationController(w.robot, sensor, w.registration.plane, w.workspace, SafetyLimits.thesis())
            ctrl.transit((2e-3, H / 2), 4e-3)
            pts, _ = ctrl.slide_points([(W - 2e-3, H / 2)], spacing=0.25e-3, start=(2e-3, H / 2))
            polls = 0
            poll = sensor.poll

            def poll_then_fail() -> int:
                nonlocal polls
                polls += 1
                if polls == 20:   # sliding: the sensor fails now
                    trigger.write_text(fault)
                return poll()

            sensor.poll = poll_then_fail  # type: ignore[method-assign]
            with pytest.raises(ProbeLost, match=match):
                ctrl.slide(pts, depth=4e-3, speed=5e-3)
        board.stop()
    assert trigger.exists(), "the slide ended before the fault"
    w.controller = ctrl
    assert_no_motion_after_fault(w, retract=True)


def _eeprom_image(words: list[int]) -> bytes:
    import struct

    body = b"PC\x01" + b"".join(struct.pack("<I", w) for w in words)
    crc = record_crc(words)
    return (body + struct.pack("<H", crc)).ljust(4096, b"\xff")


def test_calibration_upload_read_back_crc_and_corrupted_eeprom(firmware_build: Build, tmp_path: Path) -> None:
    from click.testing import CliRunner

    from palpate.cli.main import main as cli_main

    cal = reference_calibration(MODEL)
    words = calibration_words(cal)
    ee = tmp_path / "eeprom.bin"
    # 1. A blank board; upload through the CLI (fit + --upload), read back.
    pos = np.linspace(0, 11.8e-3, 119)
    pts = tmp_path / "points.csv"
    u = MODEL.unwrapped_counts(pos)
    pts.write_text("position_m,counts\n" + "".join(f"{p:.9e},{c:.6f}\n" for p, c in zip(pos, u, strict=True)))
    with Board(firmware_build, tmp_path, eeprom_out=ee) as board:
        res = CliRunner().invoke(cli_main, ["probe", "calibrate", str(pts), "-o", str(tmp_path / "cal.json"), "--upload", board.pty])
        assert res.exit_code == 0, res.output
        assert "read back and verified" in res.output
        uploaded = Calibration.load(tmp_path / "cal.json")
        with FirmwareLink(board.pty) as link:
            back = link.read_calibration()
            assert back.state == "OK" and back.crc_ok
            assert list(back.words) == calibration_words(uploaded)
            assert back.calibration is not None
            x = np.linspace(-2000, 30000, 50)
            assert np.max(np.abs(back.calibration.linearize(x) - uploaded.linearize(x))) < 1e-9
            # now the reference calibration, through the API
            assert link.upload(cal).crc == record_crc(words)
    image = ee.read_bytes()
    assert image == _eeprom_image(words)  # the device wrote the record palpate computes
    # 2. Power-cycle with that EEPROM: reported OK at start, the same words.
    with Board(firmware_build, tmp_path, eeprom_in=ee) as board:
        with SerialProbe(board.url, baudrate=BAUD) as probe:
            time.sleep(0.2)
            msgs = [m for m in probe.parser.messages if m.kind == "CAL"]
        with FirmwareLink(board.pty) as link:
            assert list(link.read_calibration().words) == words
            assert link.set_mode("chain") == "chain"
        board.stop()
    assert msgs and msgs[0].fields == ("OK", f"{record_crc(words):04X}")
    assert "!CAL,OK" in board.stderr
    # 3. One flipped bit in a coefficient: reported BAD at start, never used.
    bad = bytearray(image)
    bad[3 + 4 * 3 + 1] ^= 0x04
    ee_bad = tmp_path / "eeprom-bad.bin"
    ee_bad.write_bytes(bytes(bad))
    with Board(firmware_build, tmp_path, eeprom_in=ee_bad) as board:
        with SerialProbe(board.url, baudrate=BAUD) as probe:
            time.sleep(0.2)
            msgs = [m for m in probe.parser.messages if m.kind == "CAL"]
        with FirmwareLink(board.pty) as link:
            back = link.read_calibration()
            with pytest.raises(ProbeError, match="CALBAD"):
                link.set_mode("chain")
        board.stop()
    boot = [line for line in board.stderr.splitlines() if "!CAL," in line]
    assert boot and "!CAL,BAD" in boot[0], board.stderr   # at start, before any command
    assert msgs and msgs[0].fields[0] == "BAD"
    assert back.state == "BAD" and not back.crc_ok and back.calibration is None


@pytest.mark.long
def test_the_watchdog_resets_a_firmware_whose_sampling_stopped(firmware_build: Build, tmp_path: Path) -> None:
    from palpate.errors import ProbeTimeout

    # Timer1's interrupt masked at 2 s of device time: no more samples, so the main loop
    # stops feeding the watchdog, which resets the MCU after 250 ms; it boots again
    # ("!BOOT,08": watchdog reset flag) and samples from seq 0.
    with Board(firmware_build, tmp_path, extra=["--stall-at", "2.0", "--echo"]) as board:
        with SerialProbe(board.url, baudrate=BAUD) as probe:
            seen = 0
            banners_before = probe.stats.banners
            with pytest.raises(ProbeTimeout, match="silent"):
                deadline = time.monotonic() + 10
                while time.monotonic() < deadline:
                    seen += len(probe.read(timeout=1.0))   # a running session ends here
            time.sleep(0.6)
            banners = probe.stats.banners
        board.stop()
    lines = board.stderr.splitlines()
    boots = [i for i, line in enumerate(lines) if line.startswith("!BOOT,")]
    assert [lines[i] for i in boots][:2] == ["!BOOT,01*3B", "!BOOT,08*32"]
    before = [line for line in lines[boots[0] : boots[1]] if line.startswith("$")]
    after = [line for line in lines[boots[1] :] if line.startswith("$")]
    assert 590 <= len(before) <= 601 and after and after[0].startswith("$0,0,")
    assert seen > 0 and banners > banners_before   # the device identified itself again
