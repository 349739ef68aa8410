"""``python -m flexbearing`` runs the command line."""

import sys

from flexbearing.replay.cli import main

sys.exit(main())
