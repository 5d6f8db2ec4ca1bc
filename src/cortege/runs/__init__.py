"""Run kinds: tracking, platoon and delayed platoon, each one module implementing the run protocol."""
