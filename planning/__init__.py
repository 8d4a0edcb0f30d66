"""The planning room, headless, one sub-package a job:

- `subject/`: a participant's head from their MRI (read, skin, MNI warp, brain, landmarks) and
  the `Subject` a folder holds;
- `targets/`: where to stimulate (clicked, from a CSV, named: MNI points, 10-10, presets; grids);
- `placement/`: tool poses on the scalp (coil, transducer), paths, reachability, mounting, aiming;
- `dose/`: the coil's E-field and the skull along an ultrasound beam;
- `plan/`: the one plan file (`plan/schema.py`), the planner that fills it, and other
  navigators' files (`plan/formats/`, each format's reader and writer in one module).
"""
