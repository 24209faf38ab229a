"""Models declared on fgraph."""
