"""The end of a run over a bus: frames still queued for a lagging recorder are read, not lost.

A recorder fed from the harness's socket can be seconds behind the plant on a loaded
one-CPU guest; plant-sim has exited by then. These tests feed the session a slow queue."""
import time

from hil.bus import wire
from hil.run import session
from hil.bus.wire import FAULT_NAMES


def _plant_frames(enc, n_ticks):
    frames = []
    for tick in range(1, n_ticks + 1):
        frames.append(enc.encode(wire.WHEEL_ENC, ENC_R=tick, ENC_L=tick))
    frames.append(enc.encode(wire.PLANT_STATUS, STATE=wire.PLANT_FINISHED, TICK=n_ticks))
    return frames


class SlowQueue:
    """recv() hands out one queued frame every `gap_s` (a recorder that lags), and the echo
    of what was sent after everything queued before it (SocketCAN's order)."""

    def __init__(self, frames, gap_s, echo):
        self.frames, self.gap_s, self.echo = list(frames), gap_s, echo
        self.read = []

    def send(self, msg):
        if self.echo:
            self.frames.append(msg)

    def recv(self, timeout):
        if not self.frames:
            time.sleep(timeout)
            return None
        time.sleep(self.gap_s)
        msg = self.frames.pop(0)
        self.read.append(msg)
        return msg


def _session(q, n_ticks):
    return session.Session(q.send, q.recv, [], (0.0, 0.0, 0.0), "fuzzy", n_ticks=n_ticks,
                           plant_done=lambda: True)      # plant-sim has already exited


def _enc_count(frames):
    return sum(1 for m in frames if wire.frame_name(m.arbitration_id) == wire.WHEEL_ENC)


def test_frames_queued_after_the_plant_exited_are_read_while_they_come():
    # 60 ticks at 50 ms each: 3 s behind, longer than the 2 s of silence that ends the wait
    q = SlowQueue(_plant_frames(wire.Encoder(), 60), gap_s=0.05, echo=True)
    s = _session(q, 60)
    s.wait_finished()
    assert s.plant_state == wire.PLANT_FINISHED
    assert _enc_count(q.read) == 60


def test_drain_reads_up_to_the_stop_frames_echo():
    q = SlowQueue(_plant_frames(wire.Encoder(), 5), gap_s=0.0, echo=True)
    s = _session(q, 5)
    s.wait_finished()
    # what the recorder has not seen yet when the run is stopped
    q.frames.extend(_plant_frames(wire.Encoder(), 40)[:-1])
    q.gap_s = 0.02
    s.stop()
    s.drain(echoed=True, quiet_s=0.01)    # a quiet spell does not end it: the echo does
    assert _enc_count(q.read) == 45
    assert q.read[-1].arbitration_id == wire.frame_id(wire.FW_CMD)
    assert q.frames == []


def test_drain_without_echo_ends_after_a_quiet_spell():
    q = SlowQueue(_plant_frames(wire.Encoder(), 5), gap_s=0.0, echo=False)
    s = _session(q, 5)
    s.wait_finished()
    q.frames.extend(_plant_frames(wire.Encoder(), 10)[:-1])
    s.stop()
    t0 = time.monotonic()
    s.drain(echoed=False, quiet_s=0.3)
    assert _enc_count(q.read) == 15
    assert 0.3 <= time.monotonic() - t0 < 5


def test_drain_without_echo_ends_at_the_firmwares_disarmed_status():
    """udp_multicast hands the harness no echo, and a live firmware's 100 ms heartbeat never
    lets the bus go quiet: the wait ends at its first FW_STATUS saying DISARMED, with every
    frame queued before that one read (not at the 30 s limit)."""
    enc = wire.Encoder()
    armed = enc.encode(wire.FW_STATUS, STATE=wire.FW_ARMED, FAULT=0)
    disarmed = enc.encode(wire.FW_STATUS, STATE=wire.FW_DISARMED, FAULT=0)
    q = SlowQueue(_plant_frames(enc, 5), gap_s=0.0, echo=False)
    s = _session(q, 5)
    s.wait_finished()
    late = _plant_frames(enc, 10)[:-1]
    q.frames.extend([armed, *late, disarmed] + [disarmed] * 400)   # 400 heartbeats: 40 s of them
    q.gap_s = 0.01
    s.stop()
    t0 = time.monotonic()
    s.drain(echoed=False, quiet_s=0.3)
    assert time.monotonic() - t0 < 5
    assert _enc_count(q.read) == 15 and q.read[-1] is disarmed
    assert len(q.frames) == 400


class Heartbeats(SlowQueue):
    """A SlowQueue that, once empty, hands out the firmware's FW_STATUS every 0.1 s for as
    long as it is read (a live, armed firmware after the plant has gone)."""

    def __init__(self, frames, enc, status=None):
        super().__init__(frames, gap_s=0.0, echo=False)
        self.enc = enc
        self.status = status or {"STATE": wire.FW_ARMED, "FAULT": 0}

    def recv(self, timeout):
        if self.frames:
            return super().recv(timeout)
        time.sleep(0.1)
        msg = self.enc.encode(wire.FW_STATUS, **self.status)
        self.read.append(msg)
        return msg


def test_a_lost_finished_frame_ends_the_run_at_the_plants_exit_not_as_a_stall():
    """On a faulty bus the plant's one PLANT_STATUS(FINISHED) may be corrupted (its CRC
    fails) or dropped: the plant's exit then ends the run once its frames stop coming,
    though the firmware's 10 Hz status never lets the bus go quiet."""
    enc = wire.Encoder()
    frames = _plant_frames(enc, 30)
    lost = bytearray(frames[-1].data)
    lost[3] ^= 0x10                                  # one bit flipped: a CRC mismatch
    frames[-1].data = lost
    q = Heartbeats(frames, enc)
    s = session.Session(q.send, q.recv, [], (0.0, 0.0, 0.0), "fuzzy", n_ticks=30,
                        plant_done=lambda: True, stall_timeout_s=10.0)
    s.wait_finished()
    assert s.plant_state == wire.PLANT_FINISHED and s.plant_tick == 30
    assert _enc_count(q.read) == 30


def test_a_stale_fault_after_the_plants_last_frame_is_the_end_of_the_run_not_a_fault_in_it():
    """FINISHED lost, the firmware left armed trips its stale-encoder guard once the
    encoders have stopped and says so at 10 Hz: the run ends at the plant's exit, and that
    fault is not the run's (as after a FINISHED seen)."""
    enc = wire.Encoder()
    frames = _plant_frames(enc, 30)[:-1]               # FINISHED dropped
    stale = FAULT_NAMES.index("STALE_ENCODER")
    q = Heartbeats(frames, enc, {"STATE": wire.FW_FAULT, "FAULT": stale})
    s = session.Session(q.send, q.recv, [], (0.0, 0.0, 0.0), "fuzzy", n_ticks=30,
                        plant_done=lambda: True, stall_timeout_s=10.0)
    s.wait_finished()
    assert s.plant_state == wire.PLANT_FINISHED and s.faults_seen == []
    # a fault reported while the plant's frames still came is the run's
    frames = _plant_frames(enc, 30)[:-1]
    frames.insert(20, enc.encode(wire.FW_STATUS, STATE=wire.FW_FAULT, FAULT=stale))
    q = Heartbeats(frames, enc, {"STATE": wire.FW_FAULT, "FAULT": stale})
    s = session.Session(q.send, q.recv, [], (0.0, 0.0, 0.0), "fuzzy", n_ticks=30,
                        plant_done=lambda: True, stall_timeout_s=10.0)
    s.wait_finished()
    assert s.faults_seen == [stale]
