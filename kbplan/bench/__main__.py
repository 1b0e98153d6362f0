"""``python -m kbplan.bench [SECTION ...]`` (``make bench``)."""

import sys

from kbplan.bench import main

sys.exit(main())
