"""specfmt: the file formats several packages read, each defined once, importing nothing of
the project (so that neither the compiler nor the harness stands on the simulator).

    specfmt.specfile    TOML helpers and SpecError (file, field, problem)
    specfmt.vehicle     specs/vehicle.toml -> Vehicle
    specfmt.fis_spec    the FIS spec (specs/paper_fis.toml) -> Spec
    specfmt.scenario    scenarios/*.toml -> Scenario (docs/scenarios.md)
    specfmt.reference   the reference trajectory a scenario describes (segments, shapes)
    specfmt.dbc         protocol/robot.dbc through cantools: frame ids, VAL_ enums
    specfmt.outputs     output folders checked before any work
    specfmt.cli_types   the argparse types lut-gen's and hil's command lines share

firmware_py reads none of them: it gets its numbers from the table artifact and the bus.
"""
