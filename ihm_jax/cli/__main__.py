"""``python -m ihm_jax.cli``: the ``ihm-jax`` command."""

import sys

from . import main

sys.exit(main())
