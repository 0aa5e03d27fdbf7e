#!/usr/bin/env python
"""One-shot assembly from a single RGB-D demonstration — command line (the commands live in pipeline/cli.py).

    python cli.py demo                       # record → learn → execute on built-in defaults
    python cli.py record --out runs/d0/demo --seed 0
    oneshot record --out runs/d0/demo        # the same, once installed (`pip install -e .`)
"""

import sys

from pipeline.cli import CAMERAS_HELP, COMMANDS, PERSONS_HELP, build_parser, main  # noqa: F401 (used as cli.X)

if __name__ == "__main__":
    sys.exit(main())
