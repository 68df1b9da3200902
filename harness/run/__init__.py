"""The run stage: a suite's YAML read and validated (``config``), expanded into cells, each cell
run in its own process (``runner`` → ``cell``), the machine it ran on described (``machine``).

It imports the base (contract, registry, pipeline, errors), the store it writes into and the
pure metrics of ``harness.analyze``; nothing above it imports it except the CLI and the API.
"""
