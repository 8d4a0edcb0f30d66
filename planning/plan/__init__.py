"""The plan file (one schema for the CLI, the UI and the exports), the planner that fills it, and other navigators' files."""
