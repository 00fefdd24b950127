import sys

from fourws.cli import main

sys.exit(main())
