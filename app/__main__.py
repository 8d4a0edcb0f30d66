from stimnav.app.cli import main

raise SystemExit(main())
