"""The AIF closed-loop ISAC agent of the paper, declared on fgraph."""
