"""``python -m chamber.cli``: the ``chamber`` command."""

import sys

from chamber.cli.main import main

sys.exit(main())
