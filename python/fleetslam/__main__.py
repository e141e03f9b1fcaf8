import sys

from fleetslam.cli import main

sys.exit(main())
