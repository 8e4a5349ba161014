"""Faults and the controlled stop: entering FAULT, the tick that ends a run in FAULT (zero
torque, or the first brake torque of a controlled stop after a supervision fault,
docs/safety.md), and the ticks of the controlled stop that follow, until standstill.

The functions take the node (controller.Firmware): a fault ends the run's trace with a row
of its own and answers with the status frames at once.
"""
from __future__ import annotations

from . import output
from .codes import STATE_FAULT
from .pose import counter_delta
from .supervision import brake_torque

STILL_TICKS = 20         # controlled stop: neither wheel more than a count from where it was
                         # this many periods ago is standstill (under 0.5 mm/s), then zero
_EX, _TAU = output.TRACE_COLUMNS.index("ex"), output.TRACE_COLUMNS.index("tau_r")


class Stop:
    """The controlled stop under way, and how the last one ended."""

    __slots__ = ("stopping", "result", "periods", "us", "still", "still_at")

    def __init__(self):
        self.stopping = False         # FAULT with a controlled stop under way
        self.result = None            # how the last controlled stop ended
        self.periods = 0              # ... after this many control periods of braking
        self.us = 0
        self.still = 0                # periods both wheels stood within a count of still_at
        self.still_at = (0, 0)

    def begin(self, enc) -> None:
        self.stopping = True
        self.result = None
        self.periods = 0
        self.us = 0
        self.still = 0
        self.still_at = enc

    def end(self, why: str) -> None:
        self.stopping = False
        self.result = why


def enter_fault(fw, code: int) -> None:
    fw.state = STATE_FAULT
    fw.fault = code
    fw.faults += 1
    fw.fault_history.append(code)


def _fault_row(fw, tau_r: int, tau_l: int) -> None:
    """The faulting tick's trace row: the state and pose now, the tick's error, gains and
    speeds as computed, the torque sent."""
    p, rf, r = fw.pose, fw.ref, fw.last
    fw.last = (fw.run_period, fw.state, fw.mode, fw.fault, p.x, p.y, p.th, rf.xr, rf.yr,
               rf.thr) + r[_EX:_TAU] + (tau_r, tau_l)
    fw.row_ready = True


def fault_tick(fw, echo: int, code: int):
    """End a tick in FAULT: zero torque, the status at once, a trace row with the code."""
    enter_fault(fw, code)
    _fault_row(fw, 0, 0)
    return [output.torque_frame(fw.tx, echo, 0, 0)] + output.status_frames(fw)


def stop_fault_tick(fw, echo: int, code: int):
    """End a tick in FAULT with a controlled stop: this tick's torque is already the
    brake's; the trace row (the run's last) carries it."""
    enter_fault(fw, code)
    p, sup = fw.pose, fw.sup
    fw.stop.begin(p.enc)
    tr = brake_torque(p.sum_s + p.sum_d, sup)
    tl = brake_torque(p.sum_s - p.sum_d, sup)
    _fault_row(fw, tr, tl)
    return [output.torque_frame(fw.tx, echo, tr, tl)] + output.status_frames(fw)


def stop_tick(fw, echo: int, enc_r: int, enc_l: int, now_us: int, periods: int):
    """One tick of the controlled stop (FAULT): each wheel braked against its measured
    speed within the torque limit until both stand still for STILL_TICKS periods, then
    zero torque. Ends early, with zero torque, on a stale or implausible encoder or
    after stop_timeout_ms. No trace row (the run ended at the fault)."""
    cal, p, st, sup = fw.cal, fw.pose, fw.stop, fw.sup
    late = now_us - fw.last_enc_us > fw.stale_us
    fw.last_enc_us = now_us
    mask, half = cal.enc_mask, cal.enc_half
    d = p.encoder_step(enc_r, enc_l, mask, half, fw.config.max_counts_per_tick * periods)
    if late or d is None:
        st.end("stale encoder" if late else "encoder jump")
        return [output.torque_frame(fw.tx, echo, 0, 0)]
    dr, dl = d
    p.add_to_window(dr + dl, dr - dl, periods)
    sr, sl = p.sum_s + p.sum_d, p.sum_s - p.sum_d
    st.periods += periods
    st.us += cal.period_us * periods
    # standstill: neither wheel more than one count (an edge it may sit on) away from
    # where it was STILL_TICKS periods ago
    qr, ql = st.still_at
    mr = counter_delta(enc_r, qr, mask, half)
    ml = counter_delta(enc_l, ql, mask, half)
    if -1 <= mr <= 1 and -1 <= ml <= 1:
        st.still += periods
    else:
        st.still = 0
        st.still_at = (enc_r, enc_l)
    if st.still >= STILL_TICKS:
        st.end("standstill")
        return [output.torque_frame(fw.tx, echo, 0, 0)]
    if st.us > sup.stop_us:
        st.end("timeout")
        return [output.torque_frame(fw.tx, echo, 0, 0)]
    return [output.torque_frame(fw.tx, echo, brake_torque(sr, sup), brake_torque(sl, sup))]
