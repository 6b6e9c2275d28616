"""The numerical core of the skin shading extension.

Nothing under this package imports ``bpy``: it runs, and is tested, in plain
Python with numpy.  Units are stated per function (mm for lengths on skin,
1/mm for curvature).
"""
