"""Shorter copies of scenarios/short_smoke.toml for the runs over a bus whose tests show
what they check in fewer ticks: the vcan suite runs in a one-CPU User-Mode Linux guest,
where a lockstep tick of Python nodes costs milliseconds, so every second of scenario is
tens of seconds of the suite. The long runs are bench/'s (bench/faults.py,
bench/cia402_compare.py)."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "scenarios" / "short_smoke.toml"


def smoke_copy(dest: Path, duration_s: float, source: Path = SMOKE) -> Path:
    """short_smoke.toml (or `source`, a 2 s scenario of this folder) in `dest` with
    run.duration_s set (its segments outlast it); a key_file the scenario names stays
    the one beside it."""
    source = Path(source)
    text = source.read_text()
    assert "duration_s = 2.0" in text
    text = text.replace("duration_s = 2.0", f"duration_s = {duration_s!r}", 1)
    key = re.search(r'^key_file = "([^"]+)"$', text, re.M)
    if key:
        text = text.replace(key.group(0), f'key_file = "{source.parent / key.group(1)}"')
    out = Path(dest) / f"{source.stem}_{duration_s:g}s.toml"
    out.write_text(text)
    return out
