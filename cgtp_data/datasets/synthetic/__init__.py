"""synthetic dataset adapter."""
