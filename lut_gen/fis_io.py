"""MATLAB .fis (Fuzzy Logic Toolbox text format, Version=2.0) export and import.

    [System]  Name, Type='mamdani', Version=2.0, NumInputs, NumOutputs, NumRules,
              AndMethod, OrMethod, ImpMethod, AggMethod, DefuzzMethod
    [InputN] / [OutputN]  Name, Range=[lo hi], NumMFs, MFk='label':'trimf',[a b c]
    [Rules]   one line per rule: input MF indices, output MF indices (weight) : connection
              e.g. "1 1 2, 1 1 1 1 (1) : 1"   (1-based; 0 = not used (don't care), -k = NOT
              MF k; connection 1 = AND, 2 = OR)

The reader takes the files as MATLAB writes them: `%` and `#` comment lines, blank lines,
Windows line ends, a byte-order mark; a NumRules that disagrees with [Rules] is a warning
(the rules win); the lut_gen comment lines below are optional.

Two things MATLAB has no field for travel in `%` comment lines (which readfis skips) and
in names: the spec's [classical] gains, sample counts and magnitude flags
(`% lut_gen: ...`), and a wrapped (periodic) input. A wrapped set that extends past the
range is written as two MFs, LABEL and LABEL~wrap (the part shifted by one period), and
every rule using it twice, once with each: with min-and, min-implication and
max-aggregation that is exactly the same system, so MATLAB evaluates it faithfully. The
importer folds such pairs back, so spec -> .fis -> spec is lossless.

MATLAB drops the `%` lines when it saves a .fis. The LABEL~wrap names survive (MF names are
kept), and a LABEL~wrap MF that is LABEL shifted by one period marks its input as wrapped
by itself, so such a file still imports; the classical gains, sample counts and magnitude
flags are then given to the importer (`lut-gen import-fis --classical ... --magnitude ...`)
where the firmware needs them (a spec with the controller's inputs and outputs).
"""
from __future__ import annotations

import re
from pathlib import Path

from specfmt.specfile import SpecError, read_text

from specfmt.fis_spec import DONT_CARE, INPUT_NAMES, NOT, OUTPUT_NAMES, Spec, Variable, spec_from_dict

WRAP = "~wrap"


def _num(x: float) -> str:
    return repr(float(x))


def _split_wrapped(v: Variable):
    """MF list for the .fis plus, per original set, the .fis MF indices (1-based) it maps to."""
    mfs, index = [], []
    for s in v.sets:
        idx = [len(mfs) + 1]
        mfs.append((s.label, s.kind, s.params))
        if v.wrap:
            for shift in (-v.span, v.span):
                sh = tuple(p + shift for p in s.params)
                if sh[0] < v.hi and sh[-1] > v.lo:        # the shifted copy reaches the range
                    idx.append(len(mfs) + 1)
                    mfs.append((s.label + WRAP, s.kind, sh))
        index.append(idx)
    return mfs, index


def to_fis(spec: Spec) -> str:
    """The .fis text; ValueError where MATLAB could not mean the same system (a wrapped set
    split in two under NOT or with sum / probor aggregation)."""
    if spec.sugeno and spec.aggregation != "sum":
        raise ValueError(f"a Takagi-Sugeno system grouped by {spec.aggregation} (fuzzylite's aggregation): in a "
                         ".fis every rule is a term of the average (MATLAB ignores AggMethod)")
    ins = [_split_wrapped(v) for v in spec.inputs]
    outs = [_split_wrapped(v) for v in spec.outputs]
    rule_lines = []
    import itertools
    n = len(spec.inputs)
    for ri, r in enumerate(spec.rules):
        choices = []
        for i in range(n):
            k = r[i]
            if k is None:
                choices.append([0])
            elif k < 0:
                if len(ins[i][1][~k]) > 1:
                    raise ValueError(f"rule {ri + 1}: NOT of the wrapped set {spec.inputs[i].labels[~k]} of "
                                     f"{spec.inputs[i].name}: MATLAB has no wrap, and NOT of a set split in "
                                     "two is not a rule per part")
                choices.append([-ins[i][1][~k][0]])
            else:
                choices.append(ins[i][1][k])
        combos = list(itertools.product(*choices))
        if len(combos) > 1 and spec.aggregation != "max":
            raise ValueError(f"rule {ri + 1} uses a wrapped set: MATLAB has no wrap, and one rule per part "
                             f"of the set means the same only under max aggregation (not {spec.aggregation})")
        w = spec.weight(ri)
        wt = "1" if w == 1.0 else _num(w)
        conn = 1 if spec.connection(ri) == "and" else 2
        codes = [_hedge_code(spec, ri, i) for i in range(n)]
        for combo in combos:
            o = [0 if r[n + j] is None else outs[j][1][r[n + j]][0] for j in range(len(spec.outputs))]
            ante = [str(x) if not h else f"{'-' if x < 0 else ''}{abs(x) + h:g}" for x, h in zip(combo, codes)]
            rule_lines.append(" ".join(ante) + ", " + " ".join(map(str, o)) + f" ({wt}) : {conn}")
    lines = ["% Written by lut-gen from " + Path(spec.path).name]
    if spec.classical:
        lines.append("% lut_gen: classical " + " ".join(f"{k}={_num(v)}" for k, v in spec.classical.items()))
    opts = [f"{k}={v}" for k, v, d in (("no_rule", spec.no_rule, "midpoint"),
                                        ("defuzz_sampling", spec.defuzz_sampling, "exact"),
                                        ("hedges", spec.hedge_style, "fuzzylite")) if v != d]
    if opts:
        lines.append("% lut_gen: options " + " ".join(opts))
    lines += [f"% lut_gen: samples input={spec.input_samples} output={spec.output_samples}",
              "[System]", f"Name='{spec.name}'", f"Type='{spec.type}'", "Version=2.0",
              f"NumInputs={len(spec.inputs)}", f"NumOutputs={len(spec.outputs)}", f"NumRules={len(rule_lines)}",
              f"AndMethod='{spec.and_method}'", f"OrMethod='{spec.or_method}'", f"ImpMethod='{spec.implication}'",
              f"AggMethod='{spec.aggregation}'", f"DefuzzMethod='{spec.defuzzifier}'", ""]
    for kind, vs, packs in (("Input", spec.inputs, ins), ("Output", spec.outputs, outs)):
        for k, (v, (mfs, _)) in enumerate(zip(vs, packs), 1):
            flags = [f for f, on in (("magnitude", v.magnitude), ("wrap", v.wrap)) if on]
            if flags or v.description or v.unit:
                lines.append(f"% lut_gen: {kind.lower()} {v.name} flags={','.join(flags) or '-'}"
                             f" unit={v.unit or '-'} description={v.description}")
            lines += [f"[{kind}{k}]", f"Name='{v.name}'", f"Range=[{_num(v.lo)} {_num(v.hi)}]", f"NumMFs={len(mfs)}"]
            for m, (lab, typ, ps) in enumerate(mfs, 1):
                lines.append(f"MF{m}='{lab}':'{typ}',[{' '.join(map(_num, ps))}]")
            lines.append("")
    lines += ["[Rules]"] + rule_lines
    return "\n".join(lines) + "\n"


def _hedge_code(spec: Spec, r: int, i: int) -> float:
    """The fraction Octave's toolkit reads as the hedges of rule r's input i (0: none)."""
    hs = spec.hedge(r, i)
    if not hs:
        return 0.0
    if hs not in OCTAVE_CODES or spec.hedge_style != "octave" and "extremely" in hs:
        raise ValueError(f"rule {r + 1}: the hedges {' '.join(hs)} of {spec.inputs[i].name}: a .fis says "
                         "only Octave's (somewhat, very, extremely as mu^3, very very)")
    return OCTAVE_CODES[hs]


_KV = re.compile(r"^(\w+)\s*=\s*(.*)$")
_MF = re.compile(r"^'([^']*)'\s*:\s*'(\w+)'\s*,\s*\[([^\]]*)\]$")
_RULE = re.compile(r"^([\d\s.\-]+),([\d\s.\-]+)\((\s*[\d.eE+\-]+\s*)\)\s*:\s*([\d.]+)$")
# Octave's toolkit: the fraction of an antecedent index is a hedge, the power the
# membership is raised to (2.3 = extremely MF 2)
OCTAVE_HEDGES = {5: ("somewhat",), 20: ("very",), 30: ("extremely",), 40: ("very", "very")}
OCTAVE_CODES = {v: k / 100 for k, v in OCTAVE_HEDGES.items()}
_COMMENT = ("%", "#")


def _is_twin(ps, base, span: float) -> bool:
    """ps is base shifted by one period (a LABEL~wrap MF written by to_fis), to the few
    digits a tool that rewrites the file may round to (pi as 3.1416)."""
    if len(ps) != len(base) or not span > 0:
        return False
    return any(all(abs(a - (b + sh)) <= 1e-3 * span for a, b in zip(ps, base))
               for sh in (-span, span))


def read_fis(path, classical: dict | None = None, magnitude=None, warnings: list | None = None,
             no_rule=None) -> Spec:
    """classical ({kx: .., ky: .., kth: .., kd: ..}) and magnitude (input names) stand in for,
    and take precedence over, the `% lut_gen:` lines; no_rule ("midpoint", "refuse" or a
    value) over the default (MATLAB's midpoint); `warnings` collects what was assumed."""
    p = Path(path)
    text = read_text(p, "a .fis file", "not a .fis", encoding="utf-8-sig")
    sections: dict = {}
    meta = {"classical": {}, "samples": {}, "vars": {}, "options": {}}
    cur = None
    for ln, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith(_COMMENT):
            m = re.match(r"%\s*lut_gen:\s*(\w+)\s+(.*)$", line)
            if m and m.group(1) in ("classical", "samples", "options"):
                for kv in m.group(2).split():
                    k, _, val = kv.partition("=")
                    meta[m.group(1)][k] = val
            elif m and m.group(1) in ("input", "output"):
                mm = re.match(r"(\w+) flags=(\S+) unit=(\S+) description=(.*)$", m.group(2))
                if mm:
                    meta["vars"][mm.group(1)] = (mm.group(2), mm.group(3), mm.group(4))
            continue
        if line.startswith("[") and line.endswith("]"):
            cur = line[1:-1]
            sections[cur] = [] if cur == "Rules" else {}
            continue
        if cur is None:
            raise SpecError(p, f"line {ln}", "text before the first [Section]")
        if cur == "Rules":
            sections[cur].append((ln, line))
            continue
        m = _KV.match(line)
        if not m:
            raise SpecError(p, f"[{cur}] line {ln}", f"expected Key=Value, got {line!r}")
        sections[cur][m.group(1)] = (ln, m.group(2).strip())

    def get(sec, key, conv=str):
        if sec not in sections or key not in sections[sec]:
            raise SpecError(p, f"[{sec}] {key}", "missing")
        ln, v = sections[sec][key]
        try:
            return conv(v)
        except ValueError:
            raise SpecError(p, f"[{sec}] {key} (line {ln})", f"cannot read {v!r}") from None

    def s(v):
        if not (len(v) >= 2 and v[0] == v[-1] == "'"):
            raise ValueError(v)
        return v[1:-1]

    def vec(v):
        v = v.strip()
        if not (v.startswith("[") and v.endswith("]")):
            raise ValueError(v)
        return [float(x) for x in v[1:-1].replace(",", " ").split()]

    kind = get("System", "Type", s).lower()
    if kind not in ("mamdani", "sugeno"):
        raise SpecError(p, "[System] Type", f"{get('System', 'Type', s)!r}: only 'mamdani' and 'sugeno' "
                        "systems are supported")
    n_in, n_out, n_rules = get("System", "NumInputs", int), get("System", "NumOutputs", int), get("System", "NumRules", int)
    doc = {"system": {"name": get("System", "Name", s),
                      "and_method": get("System", "AndMethod", s), "implication": get("System", "ImpMethod", s),
                      "or_method": get("System", "OrMethod", s) if "OrMethod" in sections.get("System", {}) else "max",
                      "aggregation": get("System", "AggMethod", s), "defuzzifier": get("System", "DefuzzMethod", s)},
           "inputs": {}, "outputs": {}, "rules": {}}
    if kind == "sugeno":
        # MATLAB's Sugeno evaluation ignores AggMethod: every rule is a term of the average
        doc["system"].update(type="sugeno", aggregation="sum")
    for k, key in (("input", "input_samples"), ("output", "output_samples")):
        if k in meta["samples"]:
            doc["system"][key] = int(meta["samples"][k])
    try:
        doc["classical"] = {k: float(v) for k, v in meta["classical"].items()}
    except ValueError:
        raise SpecError(p, "% lut_gen: classical", "not numbers") from None
    if classical:
        doc["classical"] = dict(classical)
    in_names = tuple(get(f"Input{k}", "Name", s) for k in range(1, n_in + 1))
    out_names = tuple(get(f"Output{k}", "Name", s) for k in range(1, n_out + 1))
    controller = in_names == INPUT_NAMES and out_names == OUTPUT_NAMES
    if not doc["classical"]:
        del doc["classical"]        # optional: only the firmware needs the classical gains
        if controller and warnings is not None:
            warnings.append(f"{p}: no classical gains (MATLAB drops the '% lut_gen:' lines when it "
                            "saves): the spec has the controller's inputs and outputs, and a firmware "
                            "build needs them: give `--classical kx=20,ky=20,kth=5,kd=30`")
    no_meta = not meta["vars"] and not meta["samples"]
    if no_meta and magnitude is None and warnings is not None and controller:
        warnings.append(f"{p}: no '% lut_gen:' lines (MATLAB drops them when it saves): every "
                        "input is taken as signed; name the magnitude inputs with --magnitude "
                        "(the paper's: ex,ey)")
    if magnitude is not None:
        known = [get(f"Input{k}", "Name", s) for k in range(1, n_in + 1)]
        for name in magnitude:
            if name not in known:
                raise SpecError(p, "--magnitude", f"no input {name!r} (inputs: {', '.join(known)})")
    fold = {}            # (kind, var index) -> list mapping .fis MF index -> spec set index
    twins = {}           # (kind, var index) -> the .fis MF indices (0-based) folded into a wrapped set
    names = {}
    for kind, n, dest in (("Input", n_in, "inputs"), ("Output", n_out, "outputs")):
        for k in range(1, n + 1):
            sec = f"{kind}{k}"
            name = get(sec, "Name", s)
            lo, hi = get(sec, "Range", vec)
            nmf = get(sec, "NumMFs", int)
            flags, unit, desc = meta["vars"].get(name, ("-", "-", ""))
            v = {"range": [lo, hi], "sets": {}}
            if kind == "Input" and ((name in magnitude) if magnitude is not None
                                    else "magnitude" in flags.split(",")):
                v["magnitude"] = True
            if "wrap" in flags.split(","):
                v["wrap"] = True
            if unit != "-":
                v["unit"] = unit
            if desc:
                v["description"] = desc
            mapping, labels = [], []
            for m in range(1, nmf + 1):
                ln, raw = sections[sec].get(f"MF{m}", (None, None))
                if raw is None:
                    raise SpecError(p, f"[{sec}] MF{m}", "missing")
                mm = _MF.match(raw)
                if not mm:
                    raise SpecError(p, f"[{sec}] MF{m} (line {ln})", f"expected 'label':'type',[params], got {raw!r}")
                lab, typ = mm.group(1), mm.group(2)
                if typ == "function":
                    raise SpecError(p, f"[{sec}] MF{m} (line {ln})", f"{lab}: fuzzylite's Function term (an "
                                    "expression) is not supported")
                try:
                    ps = [float(x) for x in mm.group(3).replace(",", " ").split()]
                except ValueError:
                    raise SpecError(p, f"[{sec}] MF{m} (line {ln})", f"bad parameters {mm.group(3)!r}") from None
                base = lab[:-len(WRAP)]
                if lab.endswith(WRAP) and base in labels and (
                        v.get("wrap") or (kind == "Input" and
                                          _is_twin(ps, v["sets"][base]["params"], hi - lo))):
                    v["wrap"] = True
                    mapping.append(labels.index(base))
                    twins.setdefault((kind, k - 1), set()).add(m - 1)
                    continue
                mapping.append(len(labels))
                labels.append(lab)
                v["sets"][lab] = {"type": typ, "params": ps}
            doc[dest][name] = v
            fold[(kind, k - 1)] = mapping
            twins.setdefault((kind, k - 1), set())
            names[(kind, k - 1)] = (name, labels)
    rows, weights, conns, seen = [], [], [], set()
    hedged = False
    for ln, line in sections.get("Rules", []):
        m = _RULE.match(line)
        if not m:
            raise SpecError(p, f"[Rules] line {ln}", f"expected 'i1 i2 ..., o1 o2 ... (weight) : 1', got {line!r}")
        try:
            a = [float(x) for x in m.group(1).split()]
            c = [float(x) for x in m.group(2).split()]
            w = float(m.group(3))
            conn = float(m.group(4))
        except ValueError:
            raise SpecError(p, f"[Rules] line {ln}", f"bad numbers in {line!r}") from None
        if len(a) != n_in or len(c) != n_out:
            raise SpecError(p, f"[Rules] line {ln}", f"needs {n_in} input and {n_out} output indices")
        if conn not in (1.0, 2.0):
            raise SpecError(p, f"[Rules] line {ln}", f"connection {m.group(4)}: 1 (AND) or 2 (OR)")
        if all(x == 0 for x in a):
            raise SpecError(p, f"[Rules] line {ln}", "a rule with no input named: fuzzylite writes a chained "
                            "rule (an output in the antecedent) so; a chained system is not supported")
        # whole numbers as decimals (fuzzylite writes 1.000); a fraction is Octave's hedge
        a_h, c = _indices(a, p, ln, "Input"), _indices(c, p, ln, "Output")
        a = [k for k, _ in a_h]
        if any(h for _, h in a_h):
            hedged = True
        c = [k for k, _ in c]
        row, twin = [], False
        for kind, idx in [("Input", a), ("Output", c)]:
            for i, x in enumerate(idx):
                mp = fold[(kind, i)]
                if abs(x) > len(mp):
                    raise SpecError(p, f"[Rules] line {ln}", f"{kind} {i + 1} has no MF {abs(x)}")
                if x == 0:
                    row.append(DONT_CARE)
                    continue
                lab = names[(kind, i)][1][mp[abs(x) - 1]]
                twin = twin or abs(x) - 1 in twins[(kind, i)]
                hs = " ".join(a_h[i][1]) + " " if kind == "Input" and a_h[i][1] else ""
                row.append(hs + lab if x > 0 else NOT + hs + lab)
        key = (tuple(row), w, conn)
        if twin and key in seen:        # the twin of a rule through a ~wrap MF
            continue
        seen.add(key)
        rows.append(row)
        weights.append(w)
        conns.append("and" if conn == 1.0 else "or")
    n_found = len(sections.get("Rules", []))
    if n_found != n_rules and warnings is not None:
        warnings.append(f"{p}: [System] NumRules={n_rules}, but [Rules] has {n_found} rules: "
                        "the rules are taken")
    cols = [names[("Input", i)][0] for i in range(n_in)] + [names[("Output", i)][0] for i in range(n_out)]
    doc["rules"] = {"columns": cols, "table": rows}
    if any(x != 1.0 for x in weights):
        doc["rules"]["weights"] = weights
    if any(x != "and" for x in conns):
        doc["rules"]["connections"] = conns
    if hedged:
        doc["system"]["hedges"] = "octave"
    for k, v in meta["options"].items():
        if k in ("no_rule", "defuzz_sampling", "hedges"):
            doc["system"][k] = _option(v)
    if no_rule is not None:
        doc["system"]["no_rule"] = no_rule
    spec = spec_from_dict(doc, p)
    return spec


def _option(v: str):
    try:
        return float(v)
    except ValueError:
        return v


def _indices(xs, p, ln, kind):
    """(index, hedges) per rule index of a .fis: a whole number (written as 1 or 1.000), or
    for an input an index with Octave's hedge fraction."""
    out = []
    for x in xs:
        k = int(abs(x) + 1e-9)
        frac = round((abs(x) - k) * 100)
        if frac and kind == "Output" and abs(abs(x) - k - frac / 100) <= 1e-6:
            raise SpecError(p, f"[Rules] line {ln}", f"output index {x:g}: a hedge in a consequent is not "
                            "supported")
        if abs(abs(x) - k - frac / 100) > 1e-6 or frac and frac not in OCTAVE_HEDGES:
            where = "Octave's hedges are .05 somewhat, .2 very, .3 extremely, .4 very very"
            raise SpecError(p, f"[Rules] line {ln}", f"index {x:g}: the hedge {abs(x) - k:.2g} is not "
                            f"supported ({where})")
        out.append((-k if x < 0 else k, OCTAVE_HEDGES.get(frac, ())))
    return out
