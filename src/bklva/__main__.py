"""`python -m bklva` runs the same command line as the `bklva` script."""

import sys

from bklva.cli import main

sys.exit(main())
