"""Evaluation against ground truth (`scanalign eval --gt`).

metrics: per-pair flow and pose errors, recall, step bins; sequence_metrics: trajectory
error and distance to a mesh; methods: the compared pose methods; pairs / sequences:
evaluating pair datasets / aligned sequences; summary: groups of pairs; report: tables,
JSON, markdown; plot: recall curves; run: what the CLI calls; benchmark: the benchmark.
"""
