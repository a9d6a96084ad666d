"""Training data: clean frame sets (recorded from the simulators or procedural) and paired sets made
from them by the Rust corruption engine (``crt-dataset``)."""
