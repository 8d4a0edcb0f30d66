"""stimnav's app room: the viser server, the operator's workflow, session state and the CLI."""
