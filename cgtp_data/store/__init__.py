"""The feature store: the one on-disk contract between preprocessing and the model.

``cgtp_model`` imports this package (schema and reader) and nothing else from ``cgtp_data``.
"""
