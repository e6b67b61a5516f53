import sys

from trailblazer.cli.entry import main

sys.exit(main())
