"""Shorter copies of scenarios/short_smoke.toml for the runs over a bus whose tests show
what they check in fewer ticks: the vcan suite runs in a one-CPU User-Mode Linux guest,
where a lockstep tick of Python nodes costs milliseconds, so every second of scenario is
tens of seconds of the suite. The long runs are bench/'s (bench/faults.py,
bench/cia402_compare.py)."""
from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "scenarios" / "short_smoke.toml"


def smoke_copy(dest: Path, duration_s: float) -> Path:
    """short_smoke.toml in `dest` with run.duration_s set (its segments outlast it)."""
    text = SMOKE.read_text()
    assert "duration_s = 2.0" in text
    out = Path(dest) / f"short_smoke_{duration_s:g}s.toml"
    out.write_text(text.replace("duration_s = 2.0", f"duration_s = {duration_s!r}", 1))
    return out
