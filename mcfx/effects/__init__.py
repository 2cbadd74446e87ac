"""Depth-based video effects: defocus, stereo, people removal, insertion."""
