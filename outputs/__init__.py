"""outputs: the one writer of what a run leaves: images with their headers, manifests,
experiment files, galleries, movies and benchmark reports.

It takes plain values (arrays, dicts) from the renderer and the command line and imports
neither the geometry (``fxgen`` beyond its base modules) nor Mitsuba.
"""
