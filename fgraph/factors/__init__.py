"""The factor families of fgraph, one module each."""
