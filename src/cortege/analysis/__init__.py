"""What a run or a certificate implies, in numbers: comparison bounds, the verdict, dwell-time
radii, delay margins, string stability, and the measured-against-certified checks of a run."""
