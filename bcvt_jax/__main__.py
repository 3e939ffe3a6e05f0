"""``python -m bcvt_jax``: the ``bcvt`` command."""

import sys

from _bcvt_main import main

sys.exit(main())
