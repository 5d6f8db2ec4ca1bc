"""Time signals the laws and the simulator evaluate: references, formation offsets, switching
schedules, input delays and measurement noise (each a small object with ``evaluate(t)`` or a draw)."""
