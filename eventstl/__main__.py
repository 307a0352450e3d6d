import sys

from eventstl.cli import main

sys.exit(main())
