import sys

from lidarbench.cli import entry

sys.exit(entry())
