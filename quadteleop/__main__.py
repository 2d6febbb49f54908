import sys

from quadteleop.cli import main

sys.exit(main())
