"""Files in and out, safely: bounded reads of files read whole, bounded zip extraction, atomic writes, CSV rows with one-line errors, and the reader of stimnav's own versioned JSON."""
