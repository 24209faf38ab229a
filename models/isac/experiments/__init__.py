"""Experiments: runs and shards, executors, sweeps, the reproduce pipeline, report, figures."""
