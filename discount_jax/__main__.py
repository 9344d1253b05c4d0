"""`python -m discount_jax ...` is the `discount-jax` command."""

import sys

from discount_jax.cli import main

sys.exit(main())
