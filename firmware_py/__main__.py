"""python -m firmware_py: the same as the fw-node console script."""
import sys

from .node import main

sys.exit(main())
