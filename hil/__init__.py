"""hil: the hardware-in-the-loop harness, in rooms (docs/contracts.md):

    bus/       the CAN bus: the wire, opening a bus, the in-process Links, faults, gateway
    run/       one run: config and setup, the in-process core and its clocks, the processes
    report/    a run's trace, metrics, figures, exports and live view
    studies/   compare, sweep, tune, the float oracle, attacks, fuzzing, PIL
    commands/  the CLI verbs' argparse sides (hil.cli wires them)
    sandbox/   where a CAN socket can be had (host, User-Mode Linux, QEMU)
    engine/    the fast engine of in-process runs

errors (UserError, RunCut) and scenarios (the scenario reader) serve them all."""
