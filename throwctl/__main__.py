import sys

from throwctl.cli import main

sys.exit(main())
