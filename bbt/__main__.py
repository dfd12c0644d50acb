import sys

from bbt.apps.cli import main

sys.exit(main())
