import sys

from clutch_ros.cli import main

sys.exit(main())
