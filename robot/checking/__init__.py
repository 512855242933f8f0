"""Collision checking: the exact coal checker, the sphere stage in front of it (opt-in:
``factory.default_checker(kind="spheres")``), the staged mesh checker, padded interval certification and the point2d
polygons' exact segment tests."""
