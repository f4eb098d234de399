import sys

from priboot.cli import main

sys.exit(main())
