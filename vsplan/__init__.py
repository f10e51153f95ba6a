"""vsplan: visual-servoing path planning for targets made of spheres and points."""

__version__ = "0.1.0"
# The formats of OUT/figures/ (vsplan.plots): here, so that the CLI parser imports nothing.
FIGURE_FORMATS = ("png", "pdf", "svg")
