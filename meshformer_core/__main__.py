import sys

from meshformer_core.cli import main

sys.exit(main())
