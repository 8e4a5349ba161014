"""The argparse side of hil's verbs, one module per verb (run, compare, sweep, tune, attack;
common: what run and compare share); hil.cli wires them with the verbs that live beside
their work (sandbox, gateway, export, live)."""
