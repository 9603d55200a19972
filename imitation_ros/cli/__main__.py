import sys

from imitation_ros.cli.main import main

sys.exit(main())
