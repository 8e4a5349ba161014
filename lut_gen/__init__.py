"""lut_gen: the offline compiler of the fuzzy gain scheduler into fixed-point tables.

Public API:
    lut_gen.spec.load_spec(path) -> Spec          (SpecError names file and field)
    lut_gen.mamdani.FIS.from_spec(spec)           the vectorized float Mamdani evaluator
    FIS.evaluate(ex, ey, eth) -> ndarray (N, 4)   kx, ky, kth, kd; agrees with skfuzzy.control
    lut_gen.build.build(spec, vehicle, ...)       -> (.flut bytes, report, compiler, tables)
The .flut reader is firmware_py.lut (integer only).
"""
