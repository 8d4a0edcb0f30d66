"""Built-in subjects and device geometry shipped with stimnav (see NOTICE for their terms)."""

from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parent
SUBJECTS_DIR = ASSETS_DIR / "subjects"
