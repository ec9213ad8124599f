"""argoverse dataset adapter."""
