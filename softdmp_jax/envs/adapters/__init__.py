"""Adapters from external JAX env suites to the learner's contract (`envs.base`), one file
each, each an optional extra (`pip install -e '.[gymnax]'`)."""
