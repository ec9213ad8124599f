"""CGTP model half: the network, baselines, training, inference and metrics (reads shards only)."""

__version__ = "0.1.0"
