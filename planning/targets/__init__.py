"""Where to stimulate: targets clicked, typed or read from a CSV, and named as clinicians name them (MNI points, 10-10 positions, presets), and grids of them."""
