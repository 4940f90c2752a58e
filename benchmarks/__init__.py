"""Benchmarks of the stack, each a module run from the repository: `python -m benchmarks.<name>`."""
