"""``python -m aligner.service.bench``: the bench command alone."""

import sys

from . import main

sys.exit(main())
