"""placeholder, filled in by its owner."""
from lo_core.cli import app  # noqa: F401
