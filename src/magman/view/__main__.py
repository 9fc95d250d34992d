"""``python -m magman.view``: the view server's child process (see :mod:`magman.view.server`)."""

import sys

from magman.view.server import main

sys.exit(main())
