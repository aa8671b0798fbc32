"""`python -m pipeline.cli ...`: the same as the `n2c` console script."""

import sys

from pipeline.cli import main

sys.exit(main())
