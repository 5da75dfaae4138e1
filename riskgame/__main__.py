"""``python -m riskgame``: the ``riskgame`` command."""

import sys

from riskgame.service.cli import main

sys.exit(main())
