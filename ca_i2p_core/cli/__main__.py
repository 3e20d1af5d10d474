import sys

from ca_i2p_core.cli import main

sys.exit(main())
