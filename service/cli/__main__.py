"""``python -m service.cli``: the ``demcal`` command."""

import sys

from service.cli import main

sys.exit(main())
