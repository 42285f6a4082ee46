"""Issue 31, item 5: the hostile cases a tester found, each handled. The robots here are
fakes that do exactly what each case describes: ``FakeRobot`` of tests/test_link_trust.py
in virtual time (the driver on loop://, a host clock the test sets), and ``LockstepBot``,
a robot on a socket that advances one period per HEARTBEAT or TORQUE (as
``robot-emulator --lockstep``: a SENSOR frame and a SYNC per period, no wall clock), for
``twabr run`` end to end.
"""

import os
import socket
import subprocess
import sys
import threading

import pytest

from test_driver import G
from test_link_trust import FakeRobot, armed, observer_limits
from test_driver import Rig
from twabr_drake.hardware import protocol
from twabr_drake.hardware.driver import (ARMED, FAULT, FAULT_ARM, FAULT_LATENCY, FAULT_PROTOCOL, NO_FAULT,
                                         ArmRefused)
from twabr_drake.hardware.run import check_link_delay

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def make(params):
    rigs = []

    def make(limits=None, allow_v1=True, bot=FakeRobot, **robot):
        rig = Rig(params, torque=(0.0, 0.0), limits=limits or observer_limits(params), allow_v1=allow_v1)
        rigs.append(rig)
        return rig, bot(rig, **robot)

    yield make
    for rig in rigs:
        rig.driver.port.close()


class AheadRobot(FakeRobot):
    """Acknowledges a seq ``ahead`` past the newest the host wrote (from robot time ``after`` on)."""

    ahead, after = 500, -1.0

    def _ack_at(self, t):
        ack = super()._ack_at(t)
        return None if ack is None else (ack + self.ahead) % 65536 if t >= self.after else ack


# ---------------------------------------------------------------- 1. an ack of a seq never sent

def test_a_robot_60_ms_late_acknowledging_500_ahead_is_never_armed(make):
    """The tester's robot: acts 60 ms late, acknowledges a seq 500 ahead of any sent (it was
    measured at 5 ms and driven 6 s). Its acks are no acknowledgement: no delay measured from
    them, and ARM refused naming the seq."""
    rig, bot = make(bot=AheadRobot, latency=lambda t: 0.06)
    bot.run(0.5)
    assert rig.driver.loop_delays == []  # not 5 ms: nothing measured from seqs never sent
    with pytest.raises(ArmRefused, match=r"acknowledges host frame seq \d+, which this host never sent"):
        check_link_delay(rig.driver)
    with pytest.raises(ArmRefused, match="never sent"):
        rig.driver.arm()
    assert not rig.driver.armed


def test_an_ack_jumping_500_ahead_while_armed_is_a_protocol_fault(make):
    rig, bot = make(bot=AheadRobot)
    bot.after = 1e9
    _, status = armed(rig, bot)
    assert status[ARMED] == 1 and status[FAULT] == NO_FAULT, rig.driver.fault_message()
    bot.after = rig.clock()
    status = bot.run(0.2)
    assert status[FAULT] == FAULT_PROTOCOL
    assert "which this host never sent (newest sent: seq" in rig.driver.fault_message()
    assert "+500 from it" in rig.driver.fault_message()
    assert rig.driver.sent.tolist() == [0.0, 0.0]


def test_an_old_sessions_ack_before_the_robot_heard_this_host_is_not_a_fault(make):
    """A robot still acknowledging the previous run's last seq (it was not restarted) until the
    first frame of this host reaches it: those acks are ignored, the run goes on."""
    rig, bot = make(bot=AheadRobot)
    bot.ahead, bot.after = 30000, 1e9
    start = rig.clock()
    bot.after = -1.0
    real = bot._ack_at
    bot._ack_at = lambda t: real(t) if t < start + 0.05 else FakeRobot._ack_at(bot, t)
    _, status = armed(rig, bot)
    status = bot.run(0.5)
    assert status[FAULT] == NO_FAULT and status[ARMED] == 1, rig.driver.fault_message()


# ---------------------------------------------------------------- 2. ARMED and ONBOARD after a host-mode ARM

def test_armed_and_onboard_after_a_host_mode_arm_is_a_fault(make):
    rig, bot = make()

    def onboard(n, fields):
        if fields[-1] & protocol.FLAG_ARMED:
            fields[-1] |= protocol.FLAG_ONBOARD
        return fields

    bot.override = onboard
    armed(rig, bot)
    status = bot.run(0.2)
    assert status[FAULT] == FAULT_ARM
    assert "ARMED and ONBOARD after a host-mode ARM" in rig.driver.fault_message()
    assert rig.driver.fault_time < 0.6 + 0.05  # at the first frame acknowledging the ARM
    assert rig.driver.sent.tolist() == [0.0, 0.0]


# ---------------------------------------------------------------- 11. a version change mid-session

def test_v2_then_v1_frames_is_named_a_version_change_not_a_latency(make):
    rig, bot = make()
    armed(rig, bot)
    bot.v2 = False
    status = bot.run(1.0)
    assert status[FAULT] == FAULT_PROTOCOL != FAULT_LATENCY
    assert "changed protocol version mid-session: v2 frames, then a v1 frame" in rig.driver.fault_message()


def test_a_version_change_before_arm_refuses_arm(make):
    rig, bot = make()
    bot.run(0.3)
    bot.v2 = False
    bot.run(0.1)
    with pytest.raises(ArmRefused, match="changed protocol version mid-session"):
        rig.driver.arm()
    bot.v2 = True  # back on v2, not armed: it may be armed again
    bot.run(0.3)
    _, status = armed(rig, bot, settle=0.0)
    assert status[ARMED] == 1 and status[FAULT] == NO_FAULT, rig.driver.fault_message()


# ---------------------------------------------------------------- 12. a v1 robot only when told

def test_a_v1_robot_is_armed_only_when_told(make):
    rig, bot = make(allow_v1=False, v2=False)
    bot.run(0.5)
    assert rig.driver.peer_version == protocol.V1
    with pytest.raises(ArmRefused, match=r"protocol version 1 .*latency cannot be measured.*--allow-v1"):
        rig.driver.arm()
    assert not rig.driver.armed
    told, bot1 = make(allow_v1=True, v2=False)
    _, status = armed(told, bot1)
    assert status[ARMED] == 1 and status[FAULT] == NO_FAULT


# ---------------------------------------------------------------- 3. an unconfirmed DISARM

class DisarmRobot(FakeRobot):
    """Answers each DISARM at once (the frame's ack is the DISARM's seq): ARMED still if
    ``ignore``, else disarmed."""

    ignore = True

    def __init__(self, rig, **kw):
        super().__init__(rig, **kw)
        port = rig.driver.port
        record, inject = port.write, type(port).write.__get__(port)  # the host's frames; the robot's
        self.disarms = 0

        def answer(data):
            n = record(data)
            when, seq, kind = self.writes[-1]
            if kind == protocol.DISARM and seq != self._answered:
                self._answered = seq
                self.disarms += 1
                flags = (protocol.FLAG_ARMED if self.ignore else 0) | protocol.FLAG_ACK_VALID
                self.seq += 1
                fields = (self.robot_us(when + 0.001 * self.disarms) % 2**32, 0, 0, 0, 0,
                          int(round(G * protocol.ACCEL_LSB_PER_MS2)), 0, 0, 0, flags, seq)
                inject(protocol.encode(protocol.SENSOR, self.seq, fields, protocol.V2))
            return n

        self._answered = None
        rig.driver.port.write = answer


@pytest.mark.parametrize("ignore", [True, False])
def test_a_disarm_the_robot_ignores_is_retried_and_reported(make, ignore):
    rig, bot = make(bot=DisarmRobot)
    bot.ignore = ignore
    armed(rig, bot)
    bot.run(0.1)
    assert rig.driver.confirm_disarm() is (not ignore)
    assert bot.disarms == rig.driver.disarm_tries == (3 if ignore else 1)
    assert rig.driver.timing_report()["robot_disarmed"] is (not ignore)


# ---------------------------------------------------------------- end to end: twabr run on a lockstep fake

class LockstepBot(threading.Thread):
    """A robot on a socket, lockstep: each HEARTBEAT or TORQUE advances it one period (10 ms),
    after which it sends one SENSOR frame (level, at rest; v2: acknowledging the newest host
    frame) and a SYNC. ``v1``: it answers in v1 (and takes v2 frames too, or the host's
    fallback to v1 could never happen in lockstep). ``ignore_disarm``: it stays ARMED after
    an ARM. ``ahead``: its acks are that many seqs past the newest host frame."""

    def __init__(self, v1=False, ignore_disarm=False, ahead=0):
        super().__init__(daemon=True)
        self.version = protocol.V1 if v1 else protocol.V2
        self.ignore_disarm, self.ahead = ignore_disarm, ahead
        self.server = socket.create_server(("127.0.0.1", 0))
        self.url = f"socket://127.0.0.1:{self.server.getsockname()[1]}"
        self.disarms = 0
        self.start()

    def run(self):
        conn, _ = self.server.accept()
        decoder = protocol.FrameDecoder(accept=(protocol.TORQUE, protocol.ARM, protocol.DISARM, protocol.HEARTBEAT))
        armed, ack, t_us, seq = False, None, 1000, 0
        with conn:
            while data := conn.recv(65536):
                for frame in decoder.feed(data):
                    ack = frame.seq
                    if frame.type == protocol.ARM:
                        armed = True
                    elif frame.type == protocol.DISARM:
                        self.disarms += 1
                        armed = armed and self.ignore_disarm
                    else:  # one period
                        t_us += 10_000
                        flags = protocol.FLAG_ARMED if armed else 0
                        fields = [t_us, 0, 0, 0, 0, int(round(G * protocol.ACCEL_LSB_PER_MS2)), 0, 0, 0, flags]
                        if self.version == protocol.V2:
                            fields[-1] |= protocol.FLAG_ACK_VALID
                            fields.append((ack + self.ahead) % 65536)
                        out = protocol.encode(protocol.SENSOR, seq, tuple(fields), self.version)
                        out += protocol.encode(protocol.SYNC, seq + 1, (t_us,), self.version)
                        seq += 2
                        try:
                            conn.sendall(out)
                        except OSError:
                            return


def twabr_run(bot, *flags):
    return subprocess.run([sys.executable, "-m", "twabr_drake.cli", "run", "--port", bot.url, "--lockstep",
                           "--duration", "0.3", *flags], capture_output=True, text=True, timeout=120, cwd=REPO)


def test_twabr_run_a_robot_ignoring_disarm_exits_3_saying_so():
    bot = LockstepBot(ignore_disarm=True)
    run = twabr_run(bot, "--json")
    assert run.returncode == 3, run.stderr
    assert "the robot still reports ARMED after 3 DISARMs: it ignores DISARM" in run.stderr
    import json

    report = json.loads(run.stdout)
    assert report["robot_disarmed"] is False and report["disarm_tries"] == 3 and report["exit_code"] == 3
    obeying = LockstepBot()
    run = twabr_run(obeying, "--json")
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["robot_disarmed"] is True and json.loads(run.stdout)["disarm_tries"] == 1


def test_twabr_run_an_ack_500_ahead_exits_3_not_armed():
    run = twabr_run(LockstepBot(ahead=500))
    assert run.returncode == 3, run.stderr
    assert "which this host never sent" in run.stderr and "robot not armed" in run.stderr


def test_twabr_run_a_v1_robot_needs_allow_v1_and_says_its_latency_is_not_measured():
    run = twabr_run(LockstepBot(v1=True))
    assert run.returncode == 3, run.stderr
    assert "protocol version 1" in run.stderr and "--allow-v1" in run.stderr and "robot not armed" in run.stderr
    run = twabr_run(LockstepBot(v1=True), "--allow-v1")
    assert run.returncode == 0, run.stderr + run.stdout
    lines = [line for line in run.stdout.splitlines() if "latency cannot be measured" in line]
    assert len(lines) == 1 and "protocol version 1 (--allow-v1)" in lines[0]


def test_check_robot_arms_a_v1_robot_only_with_allow_v1_and_says_its_latency_is_not_measured():
    """check-robot arms the robot (after its stand checks) through the same driver: without
    --allow-v1 a v1 robot's ARM is refused (the driver's test above), with it one line says so."""
    from twabr_drake.cli import build_parser
    from twabr_drake.cli.check_robot import driver_v1_note

    parser = build_parser()
    told = parser.parse_args(["check-robot", "--port", "loop://", "--allow-v1"])
    assert told.allow_v1 is True and parser.parse_args(["check-robot", "--port", "loop://"]).allow_v1 is False
    assert "latency cannot be measured" in driver_v1_note(told)
    assert driver_v1_note(parser.parse_args(["check-robot", "--port", "loop://"])) is None
