"""One run of a scenario: the firmware's config and the run's setup (fw_config, setup), the
in-process run (core) with its two clocks (inprocess: lockstep; clocked: the plant's own),
classical backstepping at other gains (classical), fw-node and plant-sim as processes with
the harness's session (runner, session, procs, stall, partial), and the twin recorder."""
