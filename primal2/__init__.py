"""primal2: lifelong multi-agent path finding with PRIMAL2, classical planners, datasets and evaluation."""

__version__ = "0.1.0"
