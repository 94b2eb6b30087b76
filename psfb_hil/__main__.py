import sys

from psfb_hil.hil.cli import main

sys.exit(main())
