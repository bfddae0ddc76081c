"""``python -m nsac_jax`` = the ``nsac`` command."""

import sys

from nsac_jax.cli import main

sys.exit(main())
