"""The profile's configuration (node ids, polarity, scaling, timeouts) and the torque
scale from the calibration."""
from __future__ import annotations

from .. import fx
from .codec import id_collisions

# --- configuration and scaling --------------------------------------------------------------

class Cia402Config:
    """The profile's parameters, all integers (fw-node flags; defaults from the calibration).

    axes_per_node        1: two single-axis drives (protocol/wheel_drive.eds); 2: one
                         dual-axis drive, axis A right, axis B left at +0x800
                         (protocol/dual_wheel_drive.eds)
    node_ids             (right, left) CANopen node ids; with two axes per node the one
                         node's id, (node,) (default: (2, 3), or (2,))
    polarity             (right, left): +1, or -1 for a motor mounted mirrored
    rated_torque_mnm     0x6076 of the drives (mN*m): the unit of 0x6071 is 1/1000 of it
    max_torque_permille  0x6072 written to the drives and the saturation of every RPDO
    counts_per_rev       position units per wheel revolution, checked against 0x608F:01
    counter_bits         width the core's encoder difference wraps at (the calibration's)
    period_us            SYNC period = control period (the calibration's)
    velocity_every       TPDO2 (velocity actual) every n-th SYNC, 0x1801:02 (1..240); the
                         dual-axis mapping has no velocity PDO
    sdo_timeout_us       an unanswered SDO request is sent again after this long
    tpdo_timeout_us      lockstep: a cycle whose TPDO1s are not all in after this long is
                         missed (on the clock a cycle ends at the next SYNC anyway). Long:
                         TPDOs carry no SYNC number, so after a miss the late answers are
                         taken for the next cycle's, one period old.
    enable_timeout_us    ARM waits this long for OPERATION ENABLED, then FAULT
    """

    FIELDS = ("axes_per_node", "node_ids", "polarity", "rated_torque_mnm", "max_torque_permille",
              "counts_per_rev", "counter_bits", "period_us", "velocity_every",
              "sdo_timeout_us", "tpdo_timeout_us", "enable_timeout_us")

    def __init__(self, *, axes_per_node=1, node_ids=None, polarity=(1, 1),
                 rated_torque_mnm=10000, max_torque_permille=1500, counts_per_rev=65536,
                 counter_bits=24, period_us=1000, velocity_every=10, sdo_timeout_us=100000,
                 tpdo_timeout_us=1000000, enable_timeout_us=500000):
        self.axes_per_node = axes_per_node
        if node_ids is None:
            node_ids = (2,) if axes_per_node == 2 else (2, 3)
        self.node_ids = tuple(node_ids)
        self.polarity = tuple(polarity)
        self.rated_torque_mnm = rated_torque_mnm
        self.max_torque_permille = max_torque_permille
        self.counts_per_rev = counts_per_rev
        self.counter_bits = counter_bits
        self.period_us = period_us
        self.velocity_every = velocity_every
        self.sdo_timeout_us = sdo_timeout_us
        self.tpdo_timeout_us = tpdo_timeout_us
        self.enable_timeout_us = enable_timeout_us

    @classmethod
    def from_calibration(cls, cal, **overrides) -> "Cia402Config":
        """Counts, counter width and period from the core's calibration; the max torque is
        the calibration's torque limit in per mille of the rated torque (rounded)."""
        rated = overrides.get("rated_torque_mnm", 10000)
        kw = {"counts_per_rev": cal.values["counts_per_rev"],
              "counter_bits": cal.values["counter_bits"], "period_us": cal.period_us}
        if rated > 0:
            kw["max_torque_permille"] = fx.div_round(cal.tau_limit_q16 * 1000000, rated << 16)
        kw.update(overrides)
        return cls(**kw)

    def problems(self) -> list[str]:
        p = []
        ids, pol = self.node_ids, self.polarity
        if self.axes_per_node not in (1, 2):
            p.append(f"axes per node must be 1 or 2, got {self.axes_per_node}")
        elif self.axes_per_node == 2:
            if len(ids) != 1 or not isinstance(ids[0], int) or not 1 <= ids[0] <= 127:
                p.append(f"with two axes per node both wheels are on one drive: one node id "
                         f"1..127, got {','.join(map(str, ids))}")
            else:
                p.extend(id_collisions(ids, 2))
        elif len(ids) != 2 or any(not isinstance(n, int) or not 1 <= n <= 127 for n in ids):
            p.append(f"node ids must be two integers 1..127 (right,left), got {ids}")
        elif ids[0] == ids[1]:
            p.append(f"node ids must differ, got {ids[0]} twice")
        else:
            p.extend(id_collisions(ids))
        if len(pol) != 2 or any(s not in (1, -1) for s in pol):
            p.append(f"polarity must be two of +1/-1 (right,left), got {pol}")
        if not 1 <= self.rated_torque_mnm <= 1000000000:
            p.append(f"rated torque must be 1..1e9 mN*m, got {self.rated_torque_mnm}")
        if not 1 <= self.max_torque_permille <= 32767:
            p.append(f"max torque must be 1..32767 per mille, got {self.max_torque_permille}")
        if not 1 <= self.counts_per_rev <= 1 << 24:
            p.append(f"counts per revolution must be 1..2^24, got {self.counts_per_rev}")
        if not 2 <= self.counter_bits <= 24:
            p.append(f"counter bits must be 2..24, got {self.counter_bits}")
        if not 100 <= self.period_us <= 1000000:
            p.append(f"period must be 100..1000000 us, got {self.period_us}")
        if not 1 <= self.velocity_every <= 240:
            p.append(f"velocity every must be 1..240 SYNCs, got {self.velocity_every}")
        for name in ("sdo_timeout_us", "tpdo_timeout_us", "enable_timeout_us"):
            if not 1000 <= getattr(self, name) <= 60000000:
                p.append(f"{name} must be 1000..60000000, got {getattr(self, name)}")
        return p


# 2**32 * 10**6 / 2**16: tau (Q16 N*m) * 10**6 / rated (mN*m) / 2**16 = per mille
_TORQUE_SHIFT = 32


class TorqueScale:
    """Q16 N*m <-> per mille of the rated torque, integer multiply and shift per tick."""

    def __init__(self, rated_torque_mnm: int, max_permille: int):
        self.rated = rated_torque_mnm
        self.max = max_permille
        self.k = fx.div_round(1000000 << (_TORQUE_SHIFT - 16), rated_torque_mnm)

    def permille(self, tau_q16: int) -> int:
        """round(tau * 1000 / rated), halves away from zero, saturated to +-max."""
        mag = tau_q16 if tau_q16 >= 0 else -tau_q16
        p = (mag * self.k + (1 << (_TORQUE_SHIFT - 1))) >> _TORQUE_SHIFT
        if p > self.max:
            p = self.max
        return p if tau_q16 >= 0 else -p

    def q16(self, permille: int) -> int:
        """The torque a per-mille value stands for, Q16 N*m (for traces and tests)."""
        return fx.div_round(permille * self.rated << 16, 1000000)
