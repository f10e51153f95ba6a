"""vsplan: visual-servoing path planning for targets made of spheres and points."""

__version__ = "0.1.0"
