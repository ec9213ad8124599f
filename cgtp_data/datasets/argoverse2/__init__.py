"""argoverse2 dataset adapter."""
