"""``python -m piezo_experiments.bench``."""

import sys

from piezo_experiments.bench.cli import main

sys.exit(main())
