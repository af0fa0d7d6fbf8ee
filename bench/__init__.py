"""Benchmarks, run by hand (`make bench` or `python -m bench.NAME`); results in bench/results/."""
