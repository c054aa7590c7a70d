import sys

from meshformer_core.train.cli import main

sys.exit(main())
