"""Experiments: runs and shards, executors, the sweep, the reproduce pipeline, the report and figures."""
