import sys

from trimouse.cli import main

sys.exit(main())
