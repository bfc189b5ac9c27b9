"""Benchmarks: each prints its figures and returns records that are written as JSON."""
