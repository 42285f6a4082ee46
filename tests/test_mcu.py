"""The Cortex-M4F runner (QEMU mps2-an386) with the test double of a generated controller.

References: the test double's closed form recomputed in numpy (float32 / float64), the same
controller built for this computer inside the firmware core (onboard mode), the instruction
count of a loop of known length, and a second run of the same image.
"""

from pathlib import Path

import numpy as np
import pytest

from twabr_drake.hardware import mcu, protocol

if mcu.toolchain_missing():
    pytest.skip(f"Cortex-M4 tests not run: {mcu.toolchain_missing()}", allow_module_level=True)

TEST_DOUBLE = Path(__file__).parent / "firmware_test_double"
GAIN, REF_GAIN = 0.001, 0.5  # tests/firmware_test_double/twabr_controller.h
N_CALIB, N_STEPS = 50, 200


def recorded_frames():
    rng = np.random.default_rng(5)
    frames = []
    for i in range(N_CALIB + N_STEPS):
        gyro_y = int(rng.integers(-3000, 3000)) if i >= N_CALIB else int(rng.integers(10, 20))
        frames.append((5000 * i, int(rng.integers(-10**6, 10**6)), int(rng.integers(-10**6, 10**6)),
                       int(rng.integers(-500, 500)), 0, 8192, 0, gyro_y, 0, 0))
    return frames


def closed_form(frames, reference, real):
    gy = np.array([f[7] for f in frames], dtype=float)
    bias = real(np.mean(gy[:N_CALIB]))
    rate = gy[N_CALIB:].astype(real) - bias
    x_r, alpha_r = (real(v) for v in reference)
    t_r = real(GAIN) * rate + real(REF_GAIN) * x_r
    t_l = real(GAIN) * rate - real(REF_GAIN) * alpha_r
    return np.stack([t_r, t_l], axis=1).astype(float), float(bias)


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    frames = recorded_frames()
    return frames, mcu.run_on_mcu(TEST_DOUBLE, frames, calibration=N_CALIB, reference=(0.1, -0.2),
                                  workdir=tmp_path_factory.mktemp("single"))


def test_single_precision_torques_and_estimates(single):
    frames, res = single
    expected, bias = closed_form(frames, (0.1, -0.2), np.float32)
    assert res.precision == "single" and res.torque.shape == (N_STEPS, 2)
    np.testing.assert_array_equal(res.torque, expected)  # IEEE single, same operations: the same bits
    assert res.estimate[:, 0].tolist() == list(range(1, N_STEPS + 1))
    assert np.all(res.estimate[:, 1] == N_CALIB) and np.all(res.estimate[:, 2] == bias)
    assert res.estimate[:, 5].tolist() == [float(np.float32(f[0])) for f in frames[N_CALIB:]]


def test_double_precision(tmp_path):
    frames = recorded_frames()
    res = mcu.run_on_mcu(TEST_DOUBLE, frames, calibration=N_CALIB, reference=(0.1, -0.2),
                         cflags=("-DTWABR_TEST_DOUBLE_REAL=double",), workdir=tmp_path)
    expected, _ = closed_form(frames, (0.1, -0.2), np.float64)
    assert res.precision == "double"
    np.testing.assert_allclose(res.torque, expected, rtol=0, atol=1e-15)
    # software double arithmetic costs more instructions than the FPU's single
    single = mcu.run_on_mcu(TEST_DOUBLE, frames, calibration=N_CALIB, reference=(0.1, -0.2), workdir=tmp_path / "s")
    assert np.median(res.instructions) > np.median(single.instructions)


def test_a_reference_per_step(tmp_path):
    frames = recorded_frames()
    refs = np.stack([np.linspace(0, 1, N_STEPS), np.linspace(0, -0.5, N_STEPS)], axis=1)
    res = mcu.run_on_mcu(TEST_DOUBLE, frames, calibration=N_CALIB, reference=refs, workdir=tmp_path)
    gy = np.array([f[7] for f in frames], dtype=float)
    rate = gy[N_CALIB:].astype(np.float32) - np.float32(np.mean(gy[:N_CALIB]))
    r32 = refs.astype(np.float32)
    np.testing.assert_array_equal(res.torque[:, 0], np.float32(GAIN) * rate + np.float32(REF_GAIN) * r32[:, 0])
    np.testing.assert_array_equal(res.torque[:, 1], np.float32(GAIN) * rate - np.float32(REF_GAIN) * r32[:, 1])


def test_torques_equal_the_host_build_in_the_firmware_core(single):
    """The same controller compiled for this computer, run by the firmware core in onboard mode."""
    from twabr_drake.hardware import firmware_core

    if firmware_core.compiler_missing():
        pytest.skip(firmware_core.compiler_missing())
    frames, res = single
    fw = firmware_core.FirmwareCore(torque_limit=10.0, samples_per_control=1, calib_samples=N_CALIB,
                                    controller_dir=TEST_DOUBLE)
    seq = 0

    def send(msg, payload, t):
        nonlocal seq
        fw.receive(protocol.encode(msg, seq, payload, protocol.V2), t)
        seq += 1

    telemetry = []
    for i, (t, er, el, ax, ay, az, gx, gy, gz, _) in enumerate(frames):
        if i == N_CALIB:
            send(protocol.REFERENCE, (0.1, -0.2), t)
            send(protocol.ARM, (protocol.MODE_ONBOARD,), t)
        fw.set_sensors(er, el, (ax, ay, az), (gx, gy, gz))
        out = fw.sample(t)
        send(protocol.HEARTBEAT, (), t)
        telemetry += [f.payload for f in protocol.FrameDecoder(accept=(protocol.SENSOR, protocol.TELEMETRY)).feed(out)
                      if f.type == protocol.TELEMETRY]
    host = np.array([(p[2], p[3]) for p in telemetry])
    np.testing.assert_array_equal(host, res.torque)


def test_systick_counts_are_instructions_and_repeat_exactly(single, tmp_path):
    frames, res = single
    # a loop of 1,000,000 instructions: 25,000 counts of the 25 MHz SysTick (one more at a boundary)
    assert abs(res.calibration_ticks * mcu.INSTRUCTIONS_PER_TICK - mcu.CAL_INSTRUCTIONS) <= mcu.INSTRUCTIONS_PER_TICK
    again = mcu.run_image(res.elf)
    assert again == res.uart  # every count and every bit, again
    assert np.all(res.systick >= 0) and res.instructions.max() < 3000
    assert 0 < res.flash_bytes < res.image_flash_bytes and 0 < res.ram_bytes
    assert mcu.controller_size(TEST_DOUBLE) == (res.flash_bytes, res.ram_bytes)


def test_bad_inputs_and_a_broken_controller(tmp_path):
    from twabr_drake.errors import InputError

    with pytest.raises(InputError, match="twabr_controller.h"):
        mcu.run_on_mcu(tmp_path, recorded_frames())
    with pytest.raises(InputError, match="calibration"):
        mcu.run_on_mcu(TEST_DOUBLE, recorded_frames(), calibration=10**6)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "twabr_controller.h").write_text((TEST_DOUBLE / "twabr_controller.h").read_text())
    (broken / "c.c").write_text('#include "twabr_controller.h"\nvoid twabr_controller_init(void) { syntax error }\n')
    with pytest.raises(mcu.McuError, match="failed"):
        mcu.run_on_mcu(broken, recorded_frames())


# ---------------------------------------------------------------- the firmware core itself on the Cortex-M4F
def _script(rng, onboard):
    """Host chunks and sensor samples exercising the core: v1 then v2, clipping, NaN, replays,
    corruption, the watchdog, a fall, and (onboard) REFERENCE and the controller."""
    chunks, samples, seq = [], [], 0

    def host(t, msg, payload=(), version=protocol.V1, seq_override=None, corrupt=False):
        nonlocal seq
        frame = bytearray(protocol.encode(msg, seq if seq_override is None else seq_override, payload, version))
        if seq_override is None:
            seq += 1
        if corrupt:
            frame[int(rng.integers(0, len(frame) - 1))] ^= 0x5A
        chunks.append((t, bytes(frame)))

    period = 5000
    for k in range(600):
        t = period * (k + 1)
        tilt = 1.4 if 420 <= k < 450 else 0.0  # lying on the floor for 30 samples
        acc = (int(-8192 * np.sin(tilt)) + int(rng.integers(-40, 40)), 0, int(8192 * np.cos(tilt)))
        samples.append((t, int(rng.integers(-5000, 5000)), int(rng.integers(-5000, 5000)), acc,
                        (0, int(rng.integers(-300, 300)), 0), protocol.FLAG_STEPS_LOST if k == 500 else 0))
        if k == 100:
            host(t - 1000, protocol.ARM, (protocol.MODE_ONBOARD,) if onboard else (), protocol.V2 if onboard else 1)
        if 100 < k < 300 and k % 2 == 0:
            if onboard:
                host(t - 700, protocol.REFERENCE, (float(rng.normal()), float(rng.normal())), protocol.V2)
            else:
                u = (float(rng.normal() * 0.3), float(rng.choice([rng.normal() * 0.3, np.nan, np.inf, -5.0])))
                host(t - 700, protocol.TORQUE, u, protocol.V2 if k > 200 else protocol.V1, corrupt=k % 20 == 0)
        if k == 150:
            host(t - 300, protocol.ARM, seq_override=0)  # an old seq: a replay
        if k == 320:  # the watchdog trips by 340; then a new ARM, and a fall at 420
            host(t - 100, protocol.HEARTBEAT, (), protocol.V2)
        if k == 360:
            host(t - 900, protocol.ARM, (protocol.MODE_ONBOARD,) if onboard else (protocol.MODE_HOST,), protocol.V2)
        if 360 < k < 560 and k % 2 == 0:
            host(t - 500, protocol.HEARTBEAT, (), protocol.V2)
    return chunks, samples


def _host_build(chunks, samples, **config):
    from twabr_drake.hardware import firmware_core

    fw = firmware_core.FirmwareCore(**config)
    out, torque, c = b"", [], 0
    for t, enc_r, enc_l, acc, gyro, faults in samples:
        while c < len(chunks) and chunks[c][0] <= t:
            fw.receive(chunks[c][1], chunks[c][0])
            c += 1
        fw.set_hal_flags(fell=bool(faults & protocol.FLAG_FELL), watchdog=bool(faults & protocol.FLAG_WATCHDOG),
                         steps_lost=bool(faults & protocol.FLAG_STEPS_LOST))
        fw.set_sensors(enc_r, enc_l, acc, gyro)
        out += fw.sample(t)
        torque.append(fw.torque)
    return out, np.array(torque)


@pytest.mark.parametrize("onboard", [False, True], ids=["host_mode", "onboard_mode"])
def test_the_firmware_core_on_the_cortex_m4_sends_what_the_host_build_sends(tmp_path, onboard):
    from twabr_drake.hardware import firmware_core

    if firmware_core.compiler_missing():
        pytest.skip(firmware_core.compiler_missing())
    chunks, samples = _script(np.random.default_rng(9 + onboard), onboard)
    config = dict(torque_limit=0.4, samples_per_control=2, calib_samples=100,
                  controller_dir=TEST_DOUBLE if onboard else None)
    run = mcu.run_core_on_mcu(chunks, samples, workdir=tmp_path, **config)
    out, torque = _host_build(chunks, samples, **config)
    assert run.output == out  # every frame, byte for byte (little-endian, IEEE single on both)
    np.testing.assert_array_equal(run.torque, torque)
    frames = protocol.FrameDecoder(accept=(protocol.SENSOR, protocol.TELEMETRY)).feed(out)
    flags = [f.payload[9] for f in frames if f.type == protocol.SENSOR]
    # the script's silences: a stop (WATCHDOG) without a controller, a HOLD with one (issue 31)
    lost_host = protocol.FLAG_HOLD if onboard else protocol.FLAG_WATCHDOG
    assert any(f & protocol.FLAG_ARMED for f in flags) and any(f & lost_host for f in flags)
    assert any(f & protocol.FLAG_FELL for f in flags) and any(f & protocol.FLAG_STEPS_LOST for f in flags)
    assert np.any(torque != 0) and np.all(np.abs(torque) <= np.float32(0.4))
    assert (protocol.TELEMETRY in {f.type for f in frames}) == onboard
    print(f"core per sample on the Cortex-M4F ({'onboard, test double' if onboard else 'host mode'}): "
          f"median {np.median(run.instructions):.0f}, max {run.instructions.max()} instructions")
    # a sample (SENSOR frame, CRC and COBS included) costs a few thousand instructions: ~20 us at 168 MHz,
    # against a 5 ms period; the ARM of onboard mode (100 calibration calls) is the most expensive one
    assert np.median(run.instructions) < 5_000 and run.instructions.max() < 40_000
