import sys

from sphere_md.cli import main

sys.exit(main())
