import sys

from uam_offboard.cli import main

sys.exit(main())
