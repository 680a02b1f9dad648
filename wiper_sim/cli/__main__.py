"""`python -m wiper_sim.cli ...` is `wiper-sim ...`."""

import sys

from wiper_sim.cli import main

sys.exit(main())
