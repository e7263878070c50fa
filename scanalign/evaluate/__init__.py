"""Evaluation: metrics, the compared methods, reports."""
