"""raybench-grid: a uniform-grid renderer plugin for raybench (``raybench_grid.grid.UniformGrid``)."""
from raybench_grid.grid import UniformGrid

__all__ = ["UniformGrid"]
