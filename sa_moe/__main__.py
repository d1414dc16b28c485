"""``python -m sa_moe ...`` is ``sa-moe ...``."""

import sys

from sa_moe.cli import main

sys.exit(main())
