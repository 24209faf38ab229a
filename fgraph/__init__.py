"""fgraph: factor-graph message passing with closed-form Gaussian, discrete and mixture rules."""

__version__ = "0.1.0"
