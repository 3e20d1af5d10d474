"""``python -m ca_i2p``: the same as the ``ca-i2p`` command."""

import sys

from ca_i2p.cli import main

sys.exit(main())
