"""CGTP data half: dataset adapters, feature extraction and the Parquet feature store."""

__version__ = "0.1.0"
