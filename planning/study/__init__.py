"""A study at once: the study file (one row per participant), the per-participant job (build,
named targets, depths, E-field dose and %MSO, into the participant's folder with a completion
record) and the results table. No scheduler here: `stimnav batch` (app/cli/batch.py) hands
the jobs to Dask; each job is a plain function that runs anywhere the files are."""
