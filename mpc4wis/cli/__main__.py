"""``python -m mpc4wis.cli``: the ``mpc4wis`` command."""

import sys

from mpc4wis.cli import main

sys.exit(main())
