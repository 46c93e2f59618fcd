"""render: Mitsuba 3 scenes, materials, variants and image I/O for fxgen faces.

Importing this package does not set a Mitsuba variant; :func:`render.variants.use_variant` does.
"""
