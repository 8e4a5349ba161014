"""The integer-only controller node: fixed-point core, wire format, control tick, CAN node.

Nothing here uses floating point, math, numpy or the other three packages: this is the
code that would be ported to C (see tests/test_fw_ast.py).
"""
