"""The FIS spec file (specs/paper_fis.toml): loading, validation, writing.

A spec is a Mamdani system: input and output variables, each with a range and labelled
membership functions (trimf / trapmf, as in MATLAB and skfuzzy), a rule table and the
operator choices. Every problem is reported as a SpecError naming the file and the field.
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
import re
from pathlib import Path

from specfmt.specfile import SpecError, number, read_toml, reject_unknown, table

MF_ARITY = {"trimf": 3, "trapmf": 4}
DEFUZZIFIERS = ("centroid", "bisector", "mom", "som", "lom")
# Only the MATLAB Mamdani defaults are implemented; the fields exist so a spec says so.
METHODS = {"and_method": ("min",), "implication": ("min",), "aggregation": ("max",)}
OUTPUT_NAMES = ("kx", "ky", "kth", "kd")   # the firmware asks for exactly these
INPUT_NAMES = ("ex", "ey", "eth")
_LABEL_RE = re.compile(r"^[A-Za-z0-9_+\-]{1,15}$")
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]{0,7}$")


@dataclasses.dataclass(frozen=True)
class MF:
    label: str
    kind: str                    # "trimf" | "trapmf"
    params: tuple[float, ...]

    def vertices(self) -> tuple[float, ...]:
        return self.params


@dataclasses.dataclass(frozen=True)
class Variable:
    name: str
    lo: float
    hi: float
    sets: tuple[MF, ...]
    description: str = ""
    unit: str = ""
    magnitude: bool = False      # the value's absolute value is used (rules symmetric in sign)
    wrap: bool = False           # periodic universe, period hi - lo

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(s.label for s in self.sets)

    @property
    def span(self) -> float:
        return self.hi - self.lo


@dataclasses.dataclass(frozen=True)
class Spec:
    name: str
    inputs: tuple[Variable, ...]
    outputs: tuple[Variable, ...]
    rules: tuple[tuple[int, ...], ...]   # per rule: set index per input, then per output
    classical: dict
    defuzzifier: str = "centroid"
    and_method: str = "min"
    implication: str = "min"
    aggregation: str = "max"
    input_samples: int = 201
    output_samples: int = 201
    path: str = "<memory>"
    sha256: bytes = b"\0" * 32
    warnings: tuple[str, ...] = ()

    def output(self, name: str) -> Variable:
        for o in self.outputs:
            if o.name == name:
                return o
        raise KeyError(name)

    def semantic(self) -> dict:
        """Everything that defines the system (not comments, path, hash, warnings)."""
        d = dataclasses.asdict(self)
        for k in ("path", "sha256", "warnings"):
            d.pop(k)
        return d


def mf_value(mf: MF, x):
    """Membership of x (float or numpy array) in mf, skfuzzy's trimf/trapmf semantics."""
    import numpy as np
    x = np.asarray(x, dtype=float)
    if mf.kind == "trimf":
        a, b, c, d = mf.params[0], mf.params[1], mf.params[1], mf.params[2]
    else:
        a, b, c, d = mf.params
    y = np.zeros_like(x)
    y[(x >= b) & (x <= c)] = 1.0
    if b > a:
        m = (x > a) & (x < b)
        y[m] = (x[m] - a) / (b - a)
    if d > c:
        m = (x > c) & (x < d)
        y[m] = (d - x[m]) / (d - c)
    return y


def membership(var: Variable, mf: MF, x):
    """mf on var's universe: on a wrapped universe a set continues past either end."""
    import numpy as np
    y = mf_value(mf, x)
    if var.wrap:
        y = np.maximum(y, np.maximum(mf_value(mf, np.asarray(x) + var.span),
                                     mf_value(mf, np.asarray(x) - var.span)))
    return y


def var_vertices(var: Variable) -> list[float]:
    """Every MF vertex inside var's range (wrapped ones folded in), plus the ends."""
    pts = {var.lo, var.hi}
    for s in var.sets:
        for p in s.params:
            if var.wrap:
                p = (p - var.lo) % var.span + var.lo
                pts.add(p)
            elif var.lo <= p <= var.hi:
                pts.add(p)
    return sorted(pts)


def universe(var: Variable, samples: int):
    """The sampled universe: `samples` even points plus every vertex, sorted, no near-duplicates."""
    import numpy as np
    verts = np.array(var_vertices(var))
    even = np.linspace(var.lo, var.hi, samples)
    eps = 1e-9 * var.span
    keep = np.min(np.abs(even[:, None] - verts[None, :]), axis=1) > eps
    return np.unique(np.concatenate([verts, even[keep]]))


# ---------------------------------------------------------------- loading

def load_spec(path) -> Spec:
    p = Path(path)
    doc = read_toml(p)              # its errors: one plain line (missing, directory, binary)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SpecError(p, None, f"cannot read: {exc.strerror or exc}") from None
    return spec_from_dict(doc, p, sha256=hashlib.sha256(raw).digest())


def spec_from_dict(doc: dict, path="<memory>", sha256: bytes = b"\0" * 32) -> Spec:
    warnings: list[str] = []
    reject_unknown(doc, ("system", "classical", "inputs", "outputs", "rules"), path)
    sysd = table(doc, "system", path)
    reject_unknown(sysd, ("name", "and_method", "implication", "aggregation", "defuzzifier",
                          "input_samples", "output_samples"), path, prefix="system.")
    name = _string(sysd, "name", path, "system.", default="fis")
    methods = {}
    for key, allowed in METHODS.items():
        val = _string(sysd, key, path, "system.", default=allowed[0])
        if val not in allowed:
            raise SpecError(path, f"system.{key}", f"{val!r} is not supported (supported: {', '.join(allowed)})")
        methods[key] = val
    defuzz = _string(sysd, "defuzzifier", path, "system.", default="centroid")
    if defuzz not in DEFUZZIFIERS:
        raise SpecError(path, "system.defuzzifier", f"{defuzz!r} is not one of {', '.join(DEFUZZIFIERS)}")
    n_in = number(sysd, "input_samples", path, default=201, lo=11, hi=100001, integer=True, prefix="system.")
    n_out = number(sysd, "output_samples", path, default=201, lo=11, hi=100001, integer=True, prefix="system.")

    inputs = _variables(doc, "inputs", path, INPUT_NAMES, warnings)
    outputs = _variables(doc, "outputs", path, OUTPUT_NAMES, warnings)
    rules = _rules(doc, path, inputs, outputs, warnings)

    cl = table(doc, "classical", path)
    reject_unknown(cl, OUTPUT_NAMES, path, prefix="classical.")
    classical = {k: number(cl, k, path, lo=0, hi=1e4, prefix="classical.") for k in OUTPUT_NAMES}

    return Spec(name=name, inputs=inputs, outputs=outputs, rules=rules, classical=classical,
                defuzzifier=defuzz, input_samples=n_in, output_samples=n_out,
                path=str(path), sha256=sha256, warnings=tuple(warnings), **methods)


def _string(d: dict, key: str, path, prefix: str, default=None) -> str:
    if key not in d:
        if default is None:
            raise SpecError(path, prefix + key, "missing")
        return default
    v = d[key]
    if not isinstance(v, str):
        raise SpecError(path, prefix + key, f"must be a string, got {v!r}")
    return v


def _bool(d: dict, key: str, path, prefix: str) -> bool:
    v = d.get(key, False)
    if not isinstance(v, bool):
        raise SpecError(path, prefix + key, f"must be true or false, got {v!r}")
    return v


def _variables(doc, section, path, names, warnings) -> tuple[Variable, ...]:
    sec = table(doc, section, path)
    missing = [n for n in names if n not in sec]
    if missing:
        raise SpecError(path, f"{section}.{missing[0]}", f"missing (the {section} must be exactly {', '.join(names)})")
    reject_unknown(sec, names, path, prefix=section + ".")
    out = []
    for n in names:
        pre = f"{section}.{n}."
        v = table(sec, n, path, prefix=section + ".")
        reject_unknown(v, ("description", "unit", "range", "magnitude", "wrap", "sets"), path, prefix=pre)
        lo, hi = _range(v, path, pre)
        magnitude = _bool(v, "magnitude", path, pre)
        wrap = _bool(v, "wrap", path, pre)
        if section == "outputs" and (magnitude or wrap):
            raise SpecError(path, pre + ("magnitude" if magnitude else "wrap"), "only inputs can have this")
        if magnitude and lo < 0:
            raise SpecError(path, pre + "range", "a magnitude input must have a range starting at >= 0")
        sets_d = table(v, "sets", path, prefix=pre)
        if not sets_d:
            raise SpecError(path, pre + "sets", "no membership functions")
        var = Variable(name=n, lo=lo, hi=hi, sets=(), description=_string(v, "description", path, pre, ""),
                       unit=_string(v, "unit", path, pre, ""), magnitude=magnitude, wrap=wrap)
        sets = []
        seen = {}
        for label, mfd in sets_d.items():
            f = f"{pre}sets.{label}"
            if not _LABEL_RE.match(label):
                raise SpecError(path, f, "a label is 1-15 characters of letters, digits, _ + -")
            if label.lower() in seen:
                raise SpecError(path, f, f"duplicate label (same as {seen[label.lower()]!r} ignoring case)")
            seen[label.lower()] = label
            mf = _mf(mfd, path, f, label)
            for other in sets:
                if other.kind == mf.kind and other.params == mf.params:
                    raise SpecError(path, f, f"same shape as set {other.label!r}: two labels for one set")
            sets.append(mf)
        var = dataclasses.replace(var, sets=tuple(sets))
        if section == "inputs":
            _check_cover(var, path, pre, warnings)
        out.append(var)
    return tuple(out)


def _range(v, path, pre):
    r = v.get("range")
    if r is None:
        raise SpecError(path, pre + "range", "missing")
    if not isinstance(r, list) or len(r) != 2:
        raise SpecError(path, pre + "range", f"must be [lo, hi], got {r!r}")
    vals = []
    for x in r:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise SpecError(path, pre + "range", f"must hold two finite numbers, got {r!r}")
        vals.append(float(x))
    if not vals[0] < vals[1]:
        raise SpecError(path, pre + "range", f"empty range {r!r} (need lo < hi)")
    return vals[0], vals[1]


def _mf(mfd, path, f, label) -> MF:
    if not isinstance(mfd, dict):
        raise SpecError(path, f, 'must be a table like { type = "trimf", params = [a, b, c] }')
    reject_unknown(mfd, ("type", "params"), path, prefix=f + ".")
    kind = mfd.get("type")
    if kind not in MF_ARITY:
        raise SpecError(path, f + ".type", f"{kind!r} is not one of {', '.join(MF_ARITY)}")
    ps = mfd.get("params")
    if not isinstance(ps, list) or len(ps) != MF_ARITY[kind]:
        raise SpecError(path, f + ".params", f"{kind} needs {MF_ARITY[kind]} numbers, got {ps!r}")
    vals = []
    for x in ps:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise SpecError(path, f + ".params", f"must be finite numbers, got {ps!r}")
        vals.append(float(x))
    if any(b < a for a, b in zip(vals, vals[1:])):
        raise SpecError(path, f + ".params", f"must be non-decreasing, got {ps!r}")
    if vals[0] == vals[-1]:
        raise SpecError(path, f + ".params", f"zero-width set {ps!r}")
    return MF(label=label, kind=kind, params=tuple(vals))


def _check_cover(var: Variable, path, pre, warnings) -> None:
    import numpy as np
    u = universe(var, 2001)
    mus = np.array([membership(var, s, u) for s in var.sets])
    for s, mu in zip(var.sets, mus):
        if mu.max() <= 0:
            raise SpecError(path, f"{pre}sets.{s.label}", f"is zero everywhere on the range [{var.lo}, {var.hi}]")
    gap = mus.max(axis=0) <= 0
    if gap.any():
        warnings.append(f"{path}: {pre}sets: no set covers {var.name} = {u[gap][0]:g}"
                        f" (..{u[gap][-1]:g}); no rule fires there")


def _rules(doc, path, inputs, outputs, warnings):
    rd = table(doc, "rules", path)
    reject_unknown(rd, ("columns", "table"), path, prefix="rules.")
    natural = [v.name for v in inputs] + [v.name for v in outputs]
    cols = rd.get("columns", natural)
    if not isinstance(cols, list) or sorted(map(str, cols)) != sorted(natural):
        raise SpecError(path, "rules.columns", f"must name each variable once: {', '.join(natural)}")
    order = [cols.index(n) for n in natural]   # column position of each variable
    rows = rd.get("table")
    if not isinstance(rows, list) or not rows:
        raise SpecError(path, "rules.table", "missing or empty (a list of rows of set labels)")
    variables = list(inputs) + list(outputs)
    out = []
    for i, row in enumerate(rows):
        f = f"rules.table[{i}] (rule {i + 1})"
        if not isinstance(row, list) or len(row) != len(natural):
            raise SpecError(path, f, f"needs {len(natural)} labels ({', '.join(map(str, cols))}), got {row!r}")
        idx = []
        for var, col in zip(variables, order):
            lab = row[col]
            if lab not in var.labels:
                raise SpecError(path, f, f"unknown set {lab!r} for {var.name} (its sets: {', '.join(var.labels)})")
            idx.append(var.labels.index(lab))
        out.append(tuple(idx))
    n = len(inputs)
    seen = {}
    for i, r in enumerate(out):
        if r[:n] in seen:
            warnings.append(f"{path}: rules.table[{i}]: same antecedent as rule {seen[r[:n]] + 1}")
        seen.setdefault(r[:n], i)
    missing = [c for c in itertools.product(*[range(len(v.sets)) for v in inputs]) if c not in seen]
    if missing:
        names = ", ".join(f"{v.name}={v.labels[k]}" for v, k in zip(inputs, missing[0]))
        warnings.append(f"{path}: rules.table: no rule for {names}"
                        + (f" (and {len(missing) - 1} more combinations)" if len(missing) > 1 else ""))
    return tuple(out)


# ---------------------------------------------------------------- writing

def spec_to_toml(spec: Spec) -> str:
    """A spec file for `spec` (used by import-fis); loading it gives spec back."""
    def num(x: float) -> str:
        return repr(float(x))

    def q(s: str) -> str:
        return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'

    lines = ["# Written by lut-gen.", "", "[system]", f"name = {q(spec.name)}"]
    for k in ("and_method", "implication", "aggregation", "defuzzifier"):
        lines.append(f"{k} = {q(getattr(spec, k))}")
    lines += [f"input_samples = {spec.input_samples}", f"output_samples = {spec.output_samples}", "",
              "[classical]"]
    lines += [f"{k} = {num(spec.classical[k])}" for k in OUTPUT_NAMES]
    for section, vs in (("inputs", spec.inputs), ("outputs", spec.outputs)):
        for v in vs:
            lines += ["", f"[{section}.{v.name}]"]
            if v.description:
                lines.append(f"description = {q(v.description)}")
            if v.unit:
                lines.append(f"unit = {q(v.unit)}")
            lines.append(f"range = [{num(v.lo)}, {num(v.hi)}]")
            if v.magnitude:
                lines.append("magnitude = true")
            if v.wrap:
                lines.append("wrap = true")
            for s in v.sets:
                lines.append(f"sets.{q(s.label)} = {{ type = {q(s.kind)}, params = [{', '.join(map(num, s.params))}] }}")
    variables = list(spec.inputs) + list(spec.outputs)
    lines += ["", "[rules]", f"columns = [{', '.join(q(v.name) for v in variables)}]", "table = ["]
    for r in spec.rules:
        lines.append("  [" + ", ".join(q(v.labels[k]) for v, k in zip(variables, r)) + "],")
    lines.append("]")
    return "\n".join(lines) + "\n"
