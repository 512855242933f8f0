"""Collision checking: the exact coal checker, the sphere stage in front of it (the default:
``factory.default_checker``), the staged mesh checker, padded interval certification and the point2d polygons' exact
segment tests."""
