"""firmware_c: the controller node of firmware_py in C99 (src/, include/), bit-exact, and
its in-process binding (binding.py). The C files mirror firmware_py's modules:

    firmware_py            firmware_c/src
    fx.py                  fx.c, fx.h (Python's floor semantics, 128-bit helpers),
                           fx_tables.c (the sine table and wire's CRC table, generated:
                           gen_tables.py)
    wire.py                wire.c (CRC, ids), fw_robot.c (frame layouts from
                           protocol/robot.dbc by cantools: gen_frames.py)
    laws.py                laws.c
    supervision.py         supervision.c
    lut_table.py           lut_table.c
    lut.py                 lut.c
    fuzzy_rules.py         fuzzy_rules.c
    codes.py               the enums of include/fw_node.h
    config.py              config.c (FirmwareConfig, Calibration)
    intake.py              intake.c
    reference.py           reference.c
    pose.py                pose.c
    tick.py                tick.c
    stop.py                stop.c
    output.py              output.c
    controller.py          controller.c (the state machine, the dispatch, the public API)
    cmac.py, secoc.py      cmac.c, secoc.c (the authenticated commands)
    sugeno.py              sugeno.c
    node.py, busio.py,     port/socketcan/fw_node_c.c (fw-node-c, the process on a bus)
    socketcan.py
    cia402/                not ported (docs/deploy.md)

tests/test_fwc_rooms.py holds this table: each module's twin names it, the node's rooms have
their functions under the same names, and the C files include one another only downwards.

A port implements include/fw_hal.h (fw_hal_host.c is the host's, for the binding).
"""
