"""Depth engines: turn one frame's inputs (image, parallax depth, confidence, people) into full depth."""
