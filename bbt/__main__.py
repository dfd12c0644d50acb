import sys

from bbt.cli import main

sys.exit(main())
