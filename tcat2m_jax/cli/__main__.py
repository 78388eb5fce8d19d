"""`python -m tcat2m_jax.cli ...`: the `tcat2m` command."""

import sys

from tcat2m_jax.cli import main

sys.exit(main())
