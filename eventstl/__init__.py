"""eventstl: Event-based STL missions on teams of iRobot Create 2 robots."""

__version__ = "0.1.0"
