"""The CAN bus as the harness sees it: the wire (cantools on protocol/robot.dbc), opening a
bus (channel), the in-process runs' media behind one Link (link; timing: bit time and
arbitration), bus faults and the faulty gateway between two buses (`hil gateway`), a log
decoded through the DBC, the harness's authenticated frames (secoc) and the vcan peer."""
