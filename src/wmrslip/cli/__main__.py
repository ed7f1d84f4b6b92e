"""`python -m wmrslip.cli` is `wmrslip`."""

import sys

from wmrslip.cli.main import main

sys.exit(main())
