"""`python -m visgrasp.cli ...`: the same as the `visgrasp` command (the glove emulator's tests
start it this way, with the interpreter under test)."""

import sys

from . import main

sys.exit(main())
