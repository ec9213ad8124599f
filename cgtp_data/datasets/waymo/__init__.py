"""waymo dataset adapter."""
