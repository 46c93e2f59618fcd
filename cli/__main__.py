"""``python -m cli`` is ``fxgen``."""

import sys

from cli.main import main

sys.exit(main())
