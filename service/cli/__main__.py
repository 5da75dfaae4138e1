"""``python -m riskgame.service.cli``: the ``riskgame`` command."""

import sys

from . import main

sys.exit(main())
