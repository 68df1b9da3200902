"""raybench renderer plugins, one module per renderer, registered through the
``raybench.renderers`` entry-point group. Renderers know nothing of the runner, results,
config or CLI; they import numpy, their backend, `scenes` and `harness.contract`."""
