import sys

from opencood_radar.tools.cli import main

sys.exit(main())
