"""Collision checking: the exact coal checker, the staged mesh checker, padded interval certification and the
point2d polygons' exact segment tests."""
