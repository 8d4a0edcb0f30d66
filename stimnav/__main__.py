"""`python -m stimnav ...`: the command line, as the `stimnav` script."""

from stimnav.app.cli import main

raise SystemExit(main())
