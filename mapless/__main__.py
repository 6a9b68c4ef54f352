"""``python -m mapless``: the ``mapless`` command line (``mapless.cli.main``)."""

import sys

from mapless.cli import main

sys.exit(main())
