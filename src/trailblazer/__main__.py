import sys

from trailblazer.cli.main import main

sys.exit(main())
