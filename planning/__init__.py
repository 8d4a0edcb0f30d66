"""The subject, targets, tool placement, grids and paths, reachability, and the plan file. Headless."""
