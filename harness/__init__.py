"""raybench harness: renderer contract, registry, shading pipeline, runner, results, reports."""
