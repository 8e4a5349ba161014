"""What a fresh interpreter has imported after some code: for the tests of what a command
or a node process imports at start (each module costs ~40x its host time in an emulated
guest)."""
from __future__ import annotations

import subprocess
import sys


def modules_after(code: str) -> set[str]:
    """The names in sys.modules once `code` has run in a new Python process."""
    code += "\nimport sys\nprint(' '.join(sorted(sys.modules)))\n"
    return set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              check=True).stdout.split())
