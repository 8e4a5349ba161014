"""fw-node's `--profile cia402` flags and the configuration they give."""
from __future__ import annotations

from .config import Cia402Config

# --- fw-node flags -------------------------------------------------------------------------

SYNC_MODES = ("clock", "lockstep")


def _node_ids(text: str) -> tuple[int, ...]:
    """--node-ids: RIGHT,LEFT, or the one node of a dual-axis drive (its count is checked
    against --axes-per-node with the rest of the configuration)."""
    import argparse
    try:
        ids = tuple(int(x, 0) for x in text.split(","))
    except ValueError:
        ids = ()
    if len(ids) not in (1, 2):
        raise argparse.ArgumentTypeError(
            f"--node-ids must be RIGHT,LEFT (two integers) or, with --axes-per-node 2, one "
            f"integer, got {text!r}")
    return ids


def _pair(text: str, what: str, allowed=None) -> tuple[int, int]:
    import argparse
    parts = text.split(",")
    try:
        pair = tuple(int(x, 0) for x in parts)
    except ValueError:
        pair = ()
    if len(pair) != 2 or (allowed is not None and any(v not in allowed for v in pair)):
        raise argparse.ArgumentTypeError(f"{what} must be two integers RIGHT,LEFT, got {text!r}")
    return pair


def add_arguments(parser) -> None:
    """The `--profile cia402` flags of fw-node (firmware_py/node.py)."""
    d = Cia402Config()
    g = parser.add_argument_group(
        "CiA 402 drive profile (--profile cia402, docs/deploy.md)",
        "The firmware is the CANopen master and SYNC producer of the CiA 402 drives in cyclic "
        "synchronous torque mode: two single-axis drives (protocol/wheel_drive.eds), or one "
        "dual-axis drive (--axes-per-node 2, protocol/dual_wheel_drive.eds); torque, counts "
        "and period come from the table's calibration.")
    g.add_argument("--axes-per-node", type=int, choices=(1, 2), default=d.axes_per_node,
                   help="1: one drive per wheel, SYNC + 2 TPDO1 + 2 RPDO1 a cycle (default); "
                        "2: both wheels on one dual-axis drive (axis A right, axis B left, "
                        "objects at +0x800), SYNC + 1 TPDO + 1 RPDO a cycle, device control "
                        "only on a change (docs/protocol.md has the bus load of each)")
    g.add_argument("--node-ids", type=_node_ids, default=None, metavar="RIGHT,LEFT",
                   help="CANopen node ids of the right and left drive, or the one id of a "
                        "dual-axis drive (default: 2,3, or 2; node 1 collides with REF_SEG_B "
                        "0x201, 16 and 32 with other harness frames)")
    g.add_argument("--polarity", type=lambda t: _pair(t, "--polarity", (1, -1)),
                   default=d.polarity, metavar="R,L",
                   help="-1 for a motor whose positive torque drives its wheel backwards "
                        "(default: 1,1)")
    g.add_argument("--rated-torque-mnm", type=int, default=d.rated_torque_mnm, metavar="MNM",
                   help="the drives' rated torque 0x6076 in mN*m, the unit of the torque PDO "
                        "(1/1000 of it); read back from each drive, a mismatch is refused "
                        "(default: %(default)s)")
    g.add_argument("--velocity-every", type=int, default=None, metavar="N",
                   help="velocity actual 0x606C (TPDO2) every N-th SYNC, 1..240 "
                        f"(default: {d.velocity_every}; the dual-axis mapping has no velocity "
                        "PDO: the control law differentiates positions)")
    g.add_argument("--sync", choices=SYNC_MODES, default="clock",
                   help="clock: one SYNC per control period on the wall clock (real drives, "
                        "default); lockstep: the drives' answers pace the SYNC, while ARMED "
                        "the next one follows as soon as the drives answered and the torques are out "
                        "(HIL with plant-sim --profile cia402: deterministic, as fast as the "
                        "bus allows)")
    g.add_argument("--tpdo-timeout-us", type=int, default=d.tpdo_timeout_us, metavar="US",
                   help="lockstep: a cycle whose TPDOs are not in after this long is missed; "
                        "keep it long, a miss costs the lockstep one period (default: "
                        "%(default)s; on the clock a cycle ends at the next SYNC)")
    g.add_argument("--sdo-timeout-us", type=int, default=d.sdo_timeout_us, metavar="US",
                   help="an unanswered configuration SDO is sent again after this long "
                        "(default: %(default)s)")
    g.add_argument("--enable-timeout-us", type=int, default=d.enable_timeout_us, metavar="US",
                   help="an ARM waits this long for both axes to reach OPERATION ENABLED, "
                        "then FAULT (default: %(default)s)")


def config_from_args(args, cal) -> Cia402Config:
    """The profile configuration from fw-node's flags and the core's calibration; ValueError
    with every problem in one message."""
    if args.axes_per_node == 2 and args.velocity_every is not None:
        raise ValueError("--velocity-every: the dual-axis drive's mapping has no velocity "
                         "PDO (docs/protocol.md); leave it out with --axes-per-node 2")
    extra = {} if args.velocity_every is None else {"velocity_every": args.velocity_every}
    cfg = Cia402Config.from_calibration(
        cal, axes_per_node=args.axes_per_node, node_ids=args.node_ids,
        polarity=args.polarity, rated_torque_mnm=args.rated_torque_mnm,
        tpdo_timeout_us=args.tpdo_timeout_us, sdo_timeout_us=args.sdo_timeout_us,
        enable_timeout_us=args.enable_timeout_us, **extra)
    bad = cfg.problems()
    if bad:
        raise ValueError("; ".join(bad))
    return cfg
