import sys

from lidarbench.cli import main

sys.exit(main())
