"""``python -m rigctl.cli``: the same command line as ``rigctl``."""
import sys

from rigctl.cli import main

sys.exit(main())
